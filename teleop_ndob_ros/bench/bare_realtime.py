"""BENCHMARK BASELINES ONLY: the bare realtime graph, the baseline of the realtime figures.

The rig's realtime shape with no work per hop: the same nodes' timers at the run's rate on
the steady clock from a latched ``rig/start_time`` (``human_force``, ``master_sim`` and
``slave_sim`` publish on theirs; ``ttc``'s is its staleness watchdog, and it commands on
each estimate, as the rig's does), the same topics, types and QoS
(:mod:`teleop_ndob_ros.nodes.qos`), the same EventsExecutor and processes (the layout's
groups, :func:`teleop_ndob_ros.graph.layout.process_groups`), each process prepared as a
realtime node's is (:func:`~teleop_ndob_ros.nodes.timing.prepare_realtime_process`). Each
relay publishes prebuilt messages of the rig's size (the states stamped with the ROS time
of the tick); ``ndob`` publishes its two on each slave state, as the rig's does. A bare
recorder in the runner subscribes every one of them (the recorder's deep, reliable QoS) and
keeps the bytes. Its figures come from the same function as the rig's,
:func:`teleop_ndob_ros.graph.figures.timing_figures`, on what the bare recorder received.

What the bare graph misses at a rate is what rclpy and the machine cost before any work of
the rig: a rig's ``missed_pct`` or ``latency_p99_us`` below it is out of reach for any
node written in rclpy on that machine.

Run as ``python -m teleop_ndob_ros.bench.bare_realtime child DOMAIN NODES RATE`` for the
child processes.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from .. import topics as tp
from ..core.grid import NS_PER_S as _NS
from ..params import CommonParams
from .baselines import MATCH_TIMEOUT_S, _env, _msg_class, _sample
from .teardown import host_until_stopped, stop_graph

_MODULE = 'teleop_ndob_ros.bench.bare_realtime'
#: the run's start is this far ahead of the go, as the rig's (coordinator.REALTIME_START_LEAD_S)
START_LEAD_NS = 250_000_000


@dataclass(frozen=True)
class RtRelay:
    """A node of the bare realtime graph.

    :param subscribes: every data topic the rig's node subscribes (each taken, ignored).
    :param outputs: what it publishes on each tick (``timer``), or on each ``on`` message.
    :param timer: a timer at the run's rate (with ``on``, ticks that publish nothing: the
        TTC's staleness watchdog).
    """

    name: str
    subscribes: tuple[tp.Topic, ...]
    outputs: tuple[tp.Topic, ...]
    timer: bool
    on: tp.Topic | None = None


RT_RELAYS = (
    RtRelay('human_force', (), (tp.HUMAN_FORCE,), True),
    RtRelay('master_sim', (tp.HUMAN_FORCE,), (tp.MASTER_ACCEL, tp.MASTER_STATE), True),
    RtRelay('slave_sim', (tp.SLAVE_COMMAND,), (tp.SLAVE_STATE, tp.DISTURBANCE), True),
    RtRelay('ndob', (tp.SLAVE_STATE,), (tp.DISTURBANCE_ESTIMATE, tp.FEEDBACK_ESTIMATE), False,
            on=tp.SLAVE_STATE),
    RtRelay('ttc', (tp.MASTER_ACCEL, tp.MASTER_STATE, tp.SLAVE_STATE, tp.DISTURBANCE_ESTIMATE),
            (tp.SLAVE_COMMAND,), True, on=tp.DISTURBANCE_ESTIMATE),
)
#: what the bare recorder subscribes: every output of the relays
RECORDED = tuple(t for r in RT_RELAYS for t in r.outputs)


def _relay_node(spec: RtRelay, context: Any, rate_hz: float) -> Any:
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node

    from ..nodes.qos import pub_qos, sub_qos

    node = Node(spec.name, context=context, start_parameter_services=False)
    pubs = [(node.create_publisher(_msg_class(t.type_name), t.name, pub_qos(t)),
             _sample(t.type_name)) for t in spec.outputs]
    state: dict[str, Any] = {'start': None}
    steady = Clock(clock_type=ClockType.STEADY_TIME)

    def fire() -> None:
        sec, nsec = divmod(time.time_ns(), _NS)
        for pub, msg in pubs:
            if hasattr(msg, 'header'):
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
            pub.publish(msg)

    def on_timer() -> None:
        if spec.on is None and time.time_ns() >= state['start']:
            fire()

    def on_start(msg: Any) -> None:
        if state['start'] is None:
            state['start'] = msg.sec * _NS + msg.nanosec
            if spec.timer:
                node.create_timer(1.0 / rate_hz, on_timer, clock=steady)

    node.create_subscription(TimeMsg, tp.RIG_START.name, on_start, sub_qos(tp.RIG_START))
    for t in spec.subscribes:
        cb = (lambda _d: fire()) if t is spec.on else (lambda _d: None)
        node.create_subscription(_msg_class(t.type_name), t.name, cb, sub_qos(t), raw=True)
    return node


def _child(names: Sequence[str], domain_id: int, rate_hz: float) -> int:
    """Child: the relays ``names`` in one process, one EventsExecutor, until SIGTERM."""
    from ..nodes import rt
    from ..nodes.timing import prepare_realtime_process

    rt.take_placed_cpus()  # placed as the rig's processes are
    return host_until_stopped(
        lambda ctx: [_relay_node(next(r for r in RT_RELAYS if r.name == n), ctx, rate_hz)
                     for n in names],
        domain_id, prepare_realtime_process)


def measure_bare_realtime(layout: str, rate_hz: float, duration_s: float, *,
                          cpu_affinity: str = CommonParams().cpu_affinity) -> dict[str, Any]:
    """The bare realtime graph in ``layout`` at ``rate_hz`` for ``duration_s``: the keys of
    :func:`~teleop_ndob_ros.graph.figures.timing_figures`, ``cpu_pct_per_node`` (per
    process, % of a core, over the stepping: the runner's is the bare recorder's) and
    ``cpu_affinity`` (each process's CPUs as the kernel had them, with ``cpu_affinity``
    ``auto``, the rig's default: its processes placed as a rig run's are,
    :mod:`teleop_ndob_ros.graph.placement`)."""
    import numpy as np
    import rclpy
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from ..bag.codec import leading_stamp_ns
    from ..core.grid import period_ns_for
    from ..domains import leased_domain
    from ..graph.figures import timing_figures
    from ..graph.layout import process_groups
    from ..graph.placement import RunPlacement
    from ..graph.processes import pid_cpu_s
    from ..nodes.coordinator import _counting_qos
    from ..nodes.qos import pub_qos
    from ..nodes.timing import prepare_realtime_process

    with leased_domain() as did:
        groups = process_groups(layout, [r.name for r in RT_RELAYS])
        placement = RunPlacement(SimpleNamespace(timing='realtime', cpu_affinity=cpu_affinity),
                                 groups)
        placement.take()
        children = [subprocess.Popen([sys.executable, '-m', _MODULE, 'child', str(did),
                                      ','.join(g.nodes), repr(rate_hz)],
                                     env=placement.env(g.name, _env(did)),
                                     stdin=subprocess.DEVNULL) for g in groups]
        ctx = Context()
        rclpy.init(context=ctx, domain_id=did)
        ex = EventsExecutor(context=ctx)
        local = [] if groups else [_relay_node(r, ctx, rate_hz) for r in RT_RELAYS]
        rec = Node('recorder', context=ctx, start_parameter_services=False)
        got: dict[str, list[tuple[int, bytes]]] = {t.name: [] for t in RECORDED}

        def keep(name: str) -> Any:
            box = got[name]
            return lambda d: box.append((time.time_ns(), d))
        subs = [rec.create_subscription(_msg_class(t.type_name), t.name, keep(t.name),
                                        _counting_qos(t), raw=True) for t in RECORDED]
        start_pub = rec.create_publisher(TimeMsg, tp.RIG_START.name, pub_qos(tp.RIG_START))
        for n in (*local, rec):
            ex.add_node(n)
        try:
            want = {t.name: 1 + sum(t in r.subscribes for r in RT_RELAYS) for t in RECORDED}
            deadline = time.monotonic() + MATCH_TIMEOUT_S
            while not (all(s.get_publisher_count() >= 1 for s in subs)
                       and all(rec.count_subscribers(t) >= k for t, k in want.items())
                       and start_pub.get_subscription_count() >= len(RT_RELAYS)):
                if time.monotonic() > deadline:
                    raise TimeoutError(f'bare realtime graph ({layout}): not matched in '
                                       f'{MATCH_TIMEOUT_S:g} s')
                if any(c.poll() is not None for c in children):
                    raise RuntimeError(f'bare realtime graph ({layout}): a relay process '
                                       f'exited')
                ex.spin_once(timeout_sec=0.05)
            prepare_realtime_process()
            placed, _wrong = placement.read_back(
                (g.name, c.pid) for g, c in zip(groups, children, strict=True))
            start = time.time_ns() + START_LEAD_NS
            start_pub.publish(TimeMsg(sec=start // _NS, nanosec=start % _NS))
            t_go = time.monotonic() + START_LEAD_NS / _NS
            while time.monotonic() < t_go:
                ex.spin_once(timeout_sec=0.01)
            cpu0 = {c.pid: (pid_cpu_s(c.pid) or 0.0) for c in children}
            p0, w0 = time.process_time(), time.monotonic()
            while time.monotonic() < w0 + duration_s:
                ex.spin_once(timeout_sec=0.01)
            wall = time.monotonic() - w0
            cpu = {g.name: 100.0 * ((pid_cpu_s(c.pid) or 0.0) - cpu0[c.pid]) / wall
                   for g, c in zip(groups, children, strict=True)}
            cpu['runner'] = 100.0 * (time.process_time() - p0) / wall
        finally:
            stop_graph(ex, ctx, (*local, rec), children, signal.SIGTERM)
            placement.restore()
    states = got[tp.SLAVE_STATE.name]
    t_ns = np.array([t for t, _ in states], dtype=np.int64)
    stamps = np.array([leading_stamp_ns(d) for _, d in states], dtype=np.int64)
    cmd_t = np.array([t for t, _ in got[tp.SLAVE_COMMAND.name]], dtype=np.int64)
    out = timing_figures(t_ns, stamps, cmd_t, period_ns_for(rate_hz))
    out['cpu_pct_per_node'] = cpu
    out['cpu_affinity'] = placed if placement.children else {}
    out['layout'] = layout
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 4 and args[0] == 'child':
        return _child(args[2].split(','), int(args[1]), float(args[3]))
    if len(args) == 3 and args[0] == 'measure':  # by hand: measure LAYOUT RATE
        print(json.dumps(measure_bare_realtime(args[1], float(args[2]), 5.0), indent=1))
        return 0
    print('usage: python -m teleop_ndob_ros.bench.bare_realtime child DOMAIN NODES RATE | '
          'measure LAYOUT RATE', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
