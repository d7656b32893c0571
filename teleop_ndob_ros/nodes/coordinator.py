"""The run's clock: :class:`CoordinatorNode` publishes ``/clock`` and paces the graph.

**Lockstep.** ``/clock`` carries the stamp of sample ``k = 0 … N``
(``start_time_ns + k period_ns``, ``N = round(duration / period)``). Sample ``k + 1`` is
published from the callback of the ``k``-th command on ``slave/effort_controller/commands``,
so the graph runs as fast as its slowest hop and every run is the same run. With the run's
key (:mod:`~teleop_ndob_ros.nodes.auth`) only the command the rig's ttc tagged for the
current step (stamp ``t_k``) counts: an outsider's message on the topic never advances the
clock, it is counted in :attr:`CoordinatorNode.rejected` by reason. The coordinator
never waits blocking: :meth:`CoordinatorNode.stalled` tells the runner, on wall time, that a
step has taken longer than the step timeout; :func:`blame` then names the node that did not
answer from per-topic message counts in data-flow order (the first topic whose count did not
reach ``k + 1`` names its publisher).

**Realtime.** No ``/clock``: every node lives on its ROS clock (system time), as a real
driver does. The coordinator publishes the ROS time of scenario t = 0 once, on the latched
``rig/start_time`` (TRANSIENT_LOCAL, so a node restarted mid-run gets it too); the rig's
nodes start their timers on it. An external driver needs none of it. The run lasts
``duration_s`` of wall time from that start. The start time is
:data:`REALTIME_START_LEAD_S` after it is published, as a rig's clock starts once every node
is ready: each node's start-up (its log line, its timers) is over before its first period,
and the first periods are the run's like any other (:mod:`~.timing`).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..core.grid import NS_PER_S as NS
from ..core.grid import SampleGrid
from ..params import RigParams
from .auth import Signer, Verifier
from .convert import BadInputError, parse_float64_multiarray
from .qos import pub_qos, sub_qos

#: lockstep back-pressure: the recorder may be at most this many steps behind (its reader
#: queues hold 1000 messages per topic, one per step).
MAX_LAG_STEPS = 400
#: ... checked every this many steps; while paused, every RESUME_POLL_S (s).
LAG_CHECK_EVERY = 32
RESUME_POLL_S = 0.001

#: The lockstep chain: (topic, its publisher) in the order one step visits them.
CHAIN: tuple[tuple[topics.Topic, str], ...] = (
    (topics.HUMAN_FORCE, 'human_force'),
    (topics.MASTER_ACCEL, 'master_sim'),
    (topics.MASTER_STATE, 'master_sim'),
    (topics.SLAVE_STATE, 'slave_sim'),
    (topics.DISTURBANCE, 'slave_sim'),
    (topics.DISTURBANCE_ESTIMATE, 'ndob'),
    (topics.SLAVE_COMMAND, 'ttc'),
)

#: realtime: ``rig/start_time`` is published this long before scenario t = 0 (s). Measured
#: in ``single`` without it: the nodes' start callbacks (log lines, timers) ran into the
#: first periods, and the slave's first two of them were missed at 250 Hz.
REALTIME_START_LEAD_S = 0.25


def chain(*, slave: str = 'sim', master: str = 'sim', link: bool = False,
          feedback: bool = False) -> tuple[tuple[topics.Topic, str], ...]:
    """:data:`CHAIN` for a run's layout: an external slave driver publishes no
    ``slave/disturbance``; a replayed master publishes no ``human/force``. (The NDOB runs,
    and is waited for, with or without ``use_observer``: the TTC then ignores it.) With the
    network ``link`` its step marker follows the master's state (docs/network.md). With
    force ``feedback`` the master's acceleration waits for the operator's felt torque and
    the estimate, and the feedback topics follow it (docs/bilateral.md)."""
    if feedback and master == 'sim':
        base = [x for x in CHAIN if x[0] is not topics.MASTER_ACCEL]
        i = base.index((topics.MASTER_STATE, 'master_sim')) + 1
        base.insert(i, (topics.HUMAN_FELT, 'human_force'))
        j = base.index((topics.DISTURBANCE_ESTIMATE, 'ndob')) + 1
        base[j:j] = [(topics.MASTER_ACCEL, 'master_sim'),
                     *((t, 'master_sim') for t in topics.BILATERAL_TOPICS
                       if t is not topics.HUMAN_FELT)]
        return _laid_out(tuple(base), slave=slave, master=master, link=link)
    return _laid_out(CHAIN, slave=slave, master=master, link=link)


def _laid_out(chain_: Sequence[tuple[topics.Topic, str]], *, slave: str, master: str,
              link: bool) -> tuple[tuple[topics.Topic, str], ...]:
    out = []
    for topic, node in chain_:
        if slave == 'external' and node == 'slave_sim':
            if topic is topics.DISTURBANCE:
                continue
            node = 'the external slave driver'
        if master != 'sim' and node in ('human_force', 'master_sim'):
            if topic is topics.HUMAN_FORCE:
                continue
            node = 'master_replay'
        out.append((topic, node))
        if link and topic is topics.MASTER_STATE:
            out.append((topics.LINK_DELIVERED, 'link'))
    return tuple(out)


def blame(counts: Mapping[str, int], k: int,
          chain_: Sequence[tuple[topics.Topic, str]] = CHAIN) -> tuple[str, str]:
    """The node that did not answer in step ``k``: ``(node, topic)`` of the first topic in
    data-flow order whose message count is below ``k + 1``.

    :param counts: messages received per topic (relative or absolute names).
    """
    for topic, node in chain_:
        n = counts.get(topic.name, counts.get('/' + topic.name, 0))
        if n < k + 1:
            return node, topic.name
    topic, node = chain_[-1]
    return node, topic.name


class CoordinatorNode(Node):
    """Publishes ``/clock``; in lockstep advances it one sample per received command.

    :param rig: the run's parameters (rate, start time, duration, timing).
    :param recorded: lockstep back-pressure: the number of commands the recorder has taken
        so far. Stepping pauses while the recorder is more than ``max_lag`` steps behind,
        so a recorder starved of CPU (single process, GIL) never loses a sample to a full
        reader queue.
    :param gate_estimate: lockstep without the observer in the loop: a step also waits for
        ``ndob``'s estimate (False when no ndob runs).
    :param signer: the run's key: a lockstep step advances only on the command tagged
        for it; None counts every message on the command topic.
    :param abort_if: lockstep: checked every :data:`LAG_CHECK_EVERY` steps; when true the
        run stops there (the recorder's first write error). In one process the executor
        may not return to the runner while the chain keeps it busy, so the check is here.
    :param node_kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``).
    """

    def __init__(self, rig: RigParams, *, node_name: str = 'coordinator',
                 recorded: Callable[[], int] | None = None, max_lag: int = MAX_LAG_STEPS,
                 gate_estimate: bool = True, signer: Signer | None = None,
                 abort_if: Callable[[], bool] | None = None,
                 **node_kwargs: Any) -> None:
        super().__init__(node_name, start_parameter_services=False, **node_kwargs)
        c = rig.common
        self.lockstep = c.timing == 'lockstep'
        #: the run's sample grid: stamps of /clock samples 0 .. N
        self.grid = SampleGrid.of(c.rate_hz, c.duration_s, c.start_time_s)
        self.period_ns = self.grid.period_ns
        self.start_ns = self.grid.start_ns
        self.N = self.grid.steps
        self.duration_s = c.duration_s
        self.k = -1                 # the last /clock sample published (lockstep)
        self.commands = 0           # commands received (the rig's, with a signer)
        #: the recorder's per-topic counts, set by the runner for ``on_poll`` hooks (tests,
        #: benchmarks): ``{'/topic': TopicCounters}``; None outside a run
        self.recorder_counters: Callable[[], Mapping[str, Any]] | None = None
        #: messages on the command topic that did not count, by reason
        self.rejected: dict[str, int] = {}
        self._verifier = None if signer is None else Verifier(
            signer, topics.SLAVE_COMMAND.name)
        self.done = False
        #: done when the run is over: the runner spins the executor until it completes
        self.done_future: Future = Future()  # type: ignore[no-untyped-call]
        self._poll_future: Future | None = None
        self._poll_s = 0.0
        self._poll_after = 0.0
        self.started_at: float | None = None    # monotonic time of the first /clock
        self.finished_at: float | None = None
        self.last_progress: float | None = None  # monotonic time of the last step
        #: realtime: ROS time (ns) of scenario t = 0, once started
        self.start_ros_ns: int | None = None
        self._msg = Clock()
        # /clock goes out as its serialized bytes (rclpy publishes bytes as they are): the
        # 12-byte message written in place, no message conversion per step
        raw = serialize_message(self._msg)
        self._clock_wire = bytearray(raw[:12])
        self._clock_stamp = struct.Struct('<iI' if raw[1] & 1 else '>iI')
        if self.lockstep:
            self._pub = self.create_publisher(Clock, topics.CLOCK.name, pub_qos(topics.CLOCK))
        else:
            self._pub = self.create_publisher(Time, topics.RIG_START.name,
                                              pub_qos(topics.RIG_START))
        self.command_sub = self.create_subscription(
            Float64MultiArray, topics.SLAVE_COMMAND.name, self._on_command, _counting_qos(),
            raw=True)
        # Without the observer in the loop the TTC does not wait for the estimate, so nothing
        # would hold ndob to the step: it fell behind and its depth-1 input dropped samples
        # (58,654 estimates of 60,001 in a 60 s run). The step then also waits for it.
        self.estimates = 0
        self.estimate_sub: Any = None
        if self.lockstep and not rig.ttc.use_observer and gate_estimate:
            self.estimate_sub = self.create_subscription(
                JointState, topics.DISTURBANCE_ESTIMATE.name, self._on_estimate,
                _counting_qos(topics.DISTURBANCE_ESTIMATE), raw=True)
        self._timer: Any = None
        self._recorded = recorded
        self._abort_if = abort_if
        self._max_lag = max_lag
        self.paused_s = 0.0   # wall time spent waiting for the recorder
        self._paused_at: float | None = None
        self._resume: Any = None
        if self.lockstep and recorded is not None:
            self._resume = self.create_timer(RESUME_POLL_S, self._on_resume)
            self._resume.cancel()

    # -- API for the runner ----------------------------------------------------------------
    @property
    def clock_publisher(self) -> Any:
        """The publisher every rig node subscribes: ``/clock`` (lockstep) or
        ``rig/start_time`` (realtime)."""
        return self._pub

    def start(self) -> None:
        """Lockstep: publish ``/clock`` sample 0. Realtime: publish the start time,
        :data:`REALTIME_START_LEAD_S` from now (:attr:`started_at` is that moment)."""
        now = time.monotonic()
        if self.lockstep:
            self.started_at = self.last_progress = now
            self._publish(self.grid.stamp_of(0))
        else:
            self.started_at = self.last_progress = now + REALTIME_START_LEAD_S
            self.start_ros_ns = (self.get_clock().now().nanoseconds
                                 + int(REALTIME_START_LEAD_S * NS))
            msg = Time()
            msg.sec, msg.nanosec = divmod(self.start_ros_ns, NS)
            self._pub.publish(msg)
        self.k = 0

    def poll_future(self, poll_s: float) -> Future:
        """A future that completes at the first step taken ``poll_s`` (wall) from now, or
        when the run ends: the runner spins until it completes. In one process the chain
        keeps the EventsExecutor busy and its spin timeout never fires (rclpy 7.1.6), so
        without this the runner would see no signal, dead node or progress until the end."""
        fut: Future = Future()  # type: ignore[no-untyped-call]
        self._poll_future = fut
        self._poll_s = poll_s
        self._poll_after = time.monotonic() + poll_s
        if self.done:
            fut.set_result(True)  # type: ignore[no-untyped-call]
        return fut

    def sim_elapsed_s(self, now: float | None = None) -> float:
        """Sim time since sample 0 (s)."""
        if self.started_at is None:
            return 0.0
        if self.lockstep:
            return self.grid.t_of(max(self.k, 0))
        end = self.finished_at if self.finished_at is not None else (
            time.monotonic() if now is None else now)
        return min(max(0.0, end - self.started_at), self.duration_s)

    def stalled(self, now: float, timeout_s: float) -> bool:
        """Lockstep: the current step has waited longer than ``timeout_s`` (wall)."""
        return (self.lockstep and not self.done and self.last_progress is not None
                and now - self.last_progress > timeout_s)

    def poll(self, now: float) -> None:
        """Realtime: end the run once ``duration_s`` of wall time has passed."""
        if (not self.lockstep and not self.done and self.started_at is not None
                and now - self.started_at >= self.duration_s):
            self.stop()

    def stop(self) -> None:
        """Stop publishing ``/clock`` (the run is over or aborted)."""
        if self._timer is not None:
            self._timer.cancel()
        if not self.done:
            self.done = True
            self.finished_at = time.monotonic()
            self.done_future.set_result(True)  # type: ignore[no-untyped-call]
            if self._poll_future is not None and not self._poll_future.done():  # type: ignore[no-untyped-call]
                self._poll_future.set_result(True)  # type: ignore[no-untyped-call]

    # -- callbacks ---------------------------------------------------------------------------
    def _publish(self, stamp_ns: int) -> None:
        self._clock_stamp.pack_into(self._clock_wire, 4, *divmod(stamp_ns, NS))
        self._pub.publish(bytes(self._clock_wire))

    def _on_estimate(self, _data: bytes) -> None:
        self.estimates += 1
        self._maybe_advance()

    def _on_command(self, data: bytes) -> None:
        if self._verifier is not None and not self._authentic_step(data):
            return
        self.commands += 1
        self._maybe_advance()

    def _authentic_step(self, data: bytes) -> bool:
        """Lockstep: ``data`` is the rig's command for the current step (a counted
        rejection otherwise). In realtime every tagged command counts."""
        assert self._verifier is not None
        try:
            labels, values = parse_float64_multiarray(data)
            stamp = self._verifier.check_array(labels, values, data)
        except BadInputError as exc:
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            return False
        if self.lockstep and stamp != self.grid.stamp_of(self.k):
            self.rejected['not_this_step'] = self.rejected.get('not_this_step', 0) + 1
            return False
        self._verifier.accept(stamp)
        return True

    def _maybe_advance(self) -> None:
        # Command k (the k+1-th) completes step k. When the estimate is gated, so must the
        # estimate of slave state k+1 (published on command k; none after sample N): ndob has
        # then taken state k+1 before state k+2 can exist, and its depth-1 input loses none.
        complete = self.commands >= self.k + 1 and (
            self.estimate_sub is None or self.estimates >= min(self.k + 2, self.N + 1))
        if self.lockstep and not self.done and complete and not self.paused:
            if self.k >= self.N or (self._abort_if is not None
                                    and self.k % LAG_CHECK_EVERY == 0 and self._abort_if()):
                self.stop()
            elif (self._resume is not None and self.k % LAG_CHECK_EVERY == 0
                  and self._behind()):
                self._paused_at = time.monotonic()
                self._resume.reset()
            else:
                self._advance()

    @property
    def paused(self) -> bool:
        """Lockstep: waiting for the recorder to catch up."""
        return self._paused_at is not None

    def _advance(self) -> None:
        self.k += 1
        self.last_progress = now = time.monotonic()
        self._publish(self.grid.stamp_of(self.k))
        fut = self._poll_future
        if fut is not None and now >= self._poll_after and not fut.done():  # type: ignore[no-untyped-call]
            fut.set_result(True)  # type: ignore[no-untyped-call]

    def _behind(self) -> bool:
        assert self._recorded is not None
        return self.k - self._recorded() > self._max_lag

    def _on_resume(self) -> None:
        if self.done or self._behind():
            return
        self._resume.cancel()
        if self._paused_at is not None:
            self.paused_s += time.monotonic() - self._paused_at
            self._paused_at = None
        self._advance()


def _counting_qos(topic: topics.Topic = topics.SLAVE_COMMAND) -> QoSProfile:
    """A counting subscription sees every message: a deep reader history (the topic's
    publisher depth) instead of the control subscriptions' depth 1."""
    q = sub_qos(topic)
    return QoSProfile(history=q.history, depth=topic.pub_depth,  # type: ignore[no-untyped-call]
                      reliability=q.reliability, durability=q.durability)
