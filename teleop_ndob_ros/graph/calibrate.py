"""Know before you run: what rate this machine holds now, measured in under a second.

A realtime run calls :func:`calibrate` once its graph is complete and before it starts the
nodes' timers (they are idle then, waiting for ``rig/start_time``). It measures the cost of
one message hop (publish, middleware, callback: a ping-pong between two nodes of the
runner's own context, on the rig's QoS and executor kind) for :data:`CALIBRATION_S`: the
mean, so that it moves both with the CPU's speed and with the share of it this process gets
now, which is what decides the rate a layout holds.

The estimate per layout has two bench constants (``teleop-ndob bench``, docs/performance.md):

* :data:`STEPS_PER_HOP`: lockstep steps/s of the layout times the hop cost of the same bench
  run: how many hop times one full step of the graph takes, a ratio that does not depend on
  the machine's speed;
* :data:`REALTIME_SHARE`: per layout, the share of the lockstep throughput that realtime
  holds with at most 0.1 % of periods missed (``max_rate_hz / lockstep_steps_per_s``): a
  timer-driven graph needs headroom for jitter that a lockstep one does not, and how much
  depends on the layout (``single`` runs every timer on one core, ``sides`` on two).

``holds_hz = REALTIME_SHARE[layout] * STEPS_PER_HOP[layout] / hop cost``. It is a guide (as good as
the machine's load stays what it was during the calibration); the run's figures
(``missed_pct``) are the measurement.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

#: how long the ping-pong runs (s)
CALIBRATION_S = 0.3
#: wait at most this long for the two calibration endpoints to match (s)
MATCH_TIMEOUT_S = 0.5
#: per layout: lockstep steps/s x in-process hop cost (s), from the quiet bench of
#: 2026-12-15 (docs/performance.md, "The bench"): 456, 566 and 1,001 steps/s x 14.0 us
STEPS_PER_HOP = {'per-node': 0.0064, 'sides': 0.0079, 'single': 0.0140}
#: per layout: realtime's rate held (<= 0.1 % missed) / lockstep steps/s, from the same
#: bench: sides 250 Hz of 566, single 125 Hz of 1,001; per-node held none of its rungs
#: (125 Hz: 1.0 %, 250 Hz: 0.17 % missed), so its lowest rung, 125 Hz of 456
REALTIME_SHARE = {'per-node': 0.27, 'sides': 0.44, 'single': 0.125}
#: a suggested rate is at most this share of the estimate
HEADROOM = 0.9
PING_TOPIC = '_rate_calibration/ping'
PONG_TOPIC = '_rate_calibration/pong'


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate` measured and what it makes of it.

    :param hop_us: mean cost of one message hop in this process (us).
    :param roundtrips: ping-pong round trips measured.
    :param holds_hz: per layout, the estimated rate held (Hz); None where not known.
    :param rate_hz: the requested rate.
    :param layout: the run's layout.
    :param elapsed_s: how long the calibration took (s).
    """

    hop_us: float
    roundtrips: int
    holds_hz: dict[str, float | None]
    rate_hz: float
    layout: str
    elapsed_s: float = 0.0

    @property
    def held(self) -> bool | None:
        """The requested rate is within the estimate of the run's layout (None: unknown)."""
        est = self.holds_hz.get(self.layout)
        if est is None:
            return None
        return self.rate_hz <= est

    def advice(self) -> str | None:
        """One line when the rate will not be held, else None. Example: ``this machine
        holds about 480 Hz in layout per-node; 1000 Hz will miss periods; try --layout
        sides (about 1400 Hz) or --rate 400``."""
        if self.held is not False:
            return None
        est = self.holds_hz[self.layout]
        assert est is not None
        tries = []
        better = [(v, k) for k, v in self.holds_hz.items()
                  if k != self.layout and v is not None and v >= self.rate_hz]
        if better:
            v, k = max(better)
            tries.append(f'--layout {k} (about {v:,.0f} Hz)')
        tries.append(f'--rate {suggest_rate(est)}')
        return (f'this machine holds about {est:,.0f} Hz in layout {self.layout} now '
                f'(one message hop costs {self.hop_us:.0f} us); {self.rate_hz:g} Hz will miss '
                f'periods; try {" or ".join(tries)}')

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out['held'] = self.held
        return out


def suggest_rate(holds_hz: float) -> int:
    """A round rate (its leading digit) a little below ``holds_hz``: 480 -> 400,
    1400 -> 1000, 95 -> 80."""
    x = max(1.0, holds_hz * HEADROOM)
    step = 10 ** math.floor(math.log10(x))
    return max(1, int(x // step * step))


def estimate(hop_us: float, layout: str, rate_hz: float, roundtrips: int,
             elapsed_s: float = 0.0) -> Calibration:
    """The per-layout estimates from a measured hop cost."""
    holds: dict[str, float | None] = {}
    for name, steps in STEPS_PER_HOP.items():
        share = REALTIME_SHARE.get(name, 0.0)
        known = steps > 0 and share > 0 and hop_us > 0
        holds[name] = share * steps / (hop_us * 1e-6) if known else None
    return Calibration(hop_us=hop_us, roundtrips=roundtrips, holds_hz=holds, rate_hz=rate_hz,
                       layout=layout, elapsed_s=elapsed_s)


class PingPong:
    """Two nodes in one context bouncing one message: ``ping`` -> ``pong`` -> ``ping`` ...

    :param context: an initialised rclpy context.
    :param executor_kind: ``events`` or ``single_threaded``, as the runner's.
    """

    def __init__(self, context: Any, executor_kind: str = 'events') -> None:
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)  # type: ignore[no-untyped-call]
        self._msg = JointState(name=['joint1', 'joint2'], position=[0.0, 0.0],
                               velocity=[0.0, 0.0], effort=[0.0, 0.0])
        self.a = Node('rate_calibration_a', context=context, start_parameter_services=False)
        self.b = Node('rate_calibration_b', context=context, start_parameter_services=False)
        self.ping = self.a.create_publisher(JointState, PING_TOPIC, qos)
        self.pong = self.b.create_publisher(JointState, PONG_TOPIC, qos)
        self.b.create_subscription(JointState, PING_TOPIC, self._on_ping, qos, raw=True)
        self.a.create_subscription(JointState, PONG_TOPIC, self._on_pong, qos, raw=True)
        if executor_kind == 'single_threaded':
            from rclpy.executors import SingleThreadedExecutor

            self.ex: Any = SingleThreadedExecutor(context=context)
        else:
            from rclpy.experimental import EventsExecutor  # type: ignore[attr-defined]

            self.ex = EventsExecutor(context=context)
        self.ex.add_node(self.a)
        self.ex.add_node(self.b)
        self.times: list[int] = []
        self._until = 0
        from rclpy.task import Future

        self.done: Future = Future()  # type: ignore[no-untyped-call]

    def _on_ping(self, _data: bytes) -> None:
        self.pong.publish(self._msg)

    def _on_pong(self, _data: bytes) -> None:
        now = time.perf_counter_ns()
        self.times.append(now)
        if now >= self._until:
            self.done.set_result(True)  # type: ignore[no-untyped-call]
        else:
            self.ping.publish(self._msg)

    def matched(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.ping.get_subscription_count() and self.pong.get_subscription_count():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return False

    def run(self, duration_s: float) -> list[float]:
        """Round-trip times (us) for ``duration_s`` of ping-pong."""
        start = time.perf_counter_ns()
        self._until = start + int(duration_s * 1e9)
        self.times = [start]
        self.ping.publish(self._msg)
        deadline = time.monotonic() + duration_s + 1.0
        while not self.done.done() and time.monotonic() < deadline:  # type: ignore[no-untyped-call]
            self.ex.spin_until_future_complete(self.done, timeout_sec=0.05)
        t = self.times
        return [(t[i + 1] - t[i]) / 1e3 for i in range(len(t) - 1)]

    def close(self) -> None:
        for n in (self.a, self.b):
            self.ex.remove_node(n)
            n.destroy_node()  # type: ignore[no-untyped-call]
        self.ex.shutdown()


def hop_cost_us(context: Any, executor_kind: str = 'events',
                duration_s: float = CALIBRATION_S) -> tuple[float, int]:
    """``(mean hop cost (us), round trips)`` of an in-process ping-pong; ``(nan, 0)``
    if the two endpoints did not match in time."""
    import numpy as np

    pp = PingPong(context, executor_kind)
    try:
        if not pp.matched(MATCH_TIMEOUT_S):
            return float('nan'), 0
        rt = pp.run(duration_s)
    finally:
        pp.close()
    if not rt:
        return float('nan'), 0
    return float(np.mean(rt)) / 2.0, len(rt)


def calibrate(context: Any, *, executor_kind: str, layout: str, rate_hz: float) -> Calibration:
    """Measure the hop cost now (:data:`CALIBRATION_S`) and estimate each layout's rate."""
    t0 = time.monotonic()
    hop, n = hop_cost_us(context, executor_kind)
    return estimate(hop, layout, rate_hz, n, time.monotonic() - t0)


# -- during and after the run --------------------------------------------------------------
def missed_periods(diagnostics: dict[str, dict[str, str]],
                   node: str = 'slave_sim') -> tuple[int, int] | None:
    """``(missed, periods)`` so far from the slave's own timer (its latest ``diagnostics``:
    ``skipped_samples`` of ``ticks + skipped_samples``); None without those keys (an
    external driver, or before its first status)."""
    vals = diagnostics.get(node, {})
    try:
        skipped, ticks = int(vals['skipped_samples']), int(vals['ticks'])
    except (KeyError, ValueError):
        return None
    return skipped, ticks + skipped


def missed_text(diagnostics: dict[str, dict[str, str]]) -> str:
    """The progress line's part: ``missed 12 of 2,400 periods (0.50 %)``, or ''."""
    got = missed_periods(diagnostics)
    if got is None or got[1] == 0:
        return ''
    missed, periods = got
    return f'missed {missed:,} of {periods:,} periods ({100.0 * missed / periods:.2f} %)'


def rate_record(calibration: Calibration | None,
                diagnostics: dict[str, dict[str, str]]) -> dict[str, str]:
    """The bag's run record keys of a realtime run: the calibration and the periods the
    slave's timer missed (at the end of stepping)."""
    out: dict[str, str] = {}
    if calibration is not None:
        out['calibration_hop_us'] = f'{calibration.hop_us:.3f}'
        out['calibration_holds_hz'] = ', '.join(
            f'{k}: {"-" if v is None else f"{v:.0f}"}' for k, v in calibration.holds_hz.items())
    got = missed_periods(diagnostics)
    if got is not None:
        out['missed_periods'] = str(got[0])
        out['periods'] = str(got[1])
    return out


def strict_rate_error(realtime: dict[str, Any] | None, share: float) -> str | None:
    """The error of a realtime run that missed more than ``share`` of its sample periods
    (from the bag's figures), else None."""
    if not realtime or realtime.get('missed_pct') is None:
        return ('--strict-rate: the run has no missed-period figure (no slave samples '
                'recorded)')
    pct = float(realtime['missed_pct'])
    if pct / 100.0 > share:
        return (f'--strict-rate {share:g}: {pct:.3f} % of sample periods were missed '
                f'({realtime.get("missed_deadlines")} periods), more than {100 * share:g} %')
    return None
