"""``ttc``: the trajectory-tracking controller (20) on the *nominal* slave model.

Inputs: ``master/joint_states`` and ``master/joint_accelerations`` (or a filtered derivative
of the master velocity, or zero: ``master_acceleration_source``), ``slave/joint_states`` and,
with ``use_observer``, ``ndob/disturbance_estimate``. It never subscribes to
``slave/disturbance``. Output: ``slave/effort_controller/commands`` in ``joints`` order.

Lockstep: the command ``τ_k`` is computed once, as soon as master state, master acceleration
(count-paired: the k-th acceleration message belongs to the k-th master state message), slave
state and estimate all carry the same stamp ``t_k``. Without the observer it does not wait for
an estimate. Realtime, event-driven at the slave's own rate: the command is computed for the
newest slave sample as soon as it (without the observer) or its estimate (same stamp) arrives,
with the master sample nearest to it in time (and the acceleration published with that master
sample); the diagnostics name the pair (``pair_slave_stamp``, ``pair_master_stamp``,
``pair_offset_us``). It stops commanding (the slave's watchdog takes over) while the master or
slave state, or the estimate, is older than ``state_timeout_s`` by this node's ROS clock
(checked on every command and on a timer at ``rate_hz``), logging and counting why; it resumes
when fresh samples return. ``p1``/``p2`` are live. A slave state norm ``|[q, q̇]|`` above
``max_state_norm``, or a non-finite torque, is fatal.

Longer than 400 lines because the pairing of its input streams (master state and
acceleration, slave state, estimate, and the link's master) is one state machine in two
timing modes; its parts read and change the same samples.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import topics
from ..core.errors import CoreError, DivergenceError
from ..core.filters import FilteredDerivative
from ..core.ttc import TrajectoryTrackingController, validate_tracking_gains
from ..params import ParamError, TtcParams
from ..scenario import joint_limits, matrix, node_model
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import (
    BadInputError,
    Float64ArrayWriter,
    JointStateReader,
    StampCheck,
    parse_float64_multiarray,
    parse_joint_state,
    sum_sq,
    vector,
)
from .master_link import LinkedMasterInput
from .qos import pub_qos

#: accelerations kept for count pairing (only the newest few can ever pair).
_ACC_KEEP = 8
#: realtime: master samples (and their accelerations) kept to pair the one nearest in time
#: to a slave sample, and slave samples kept to meet their estimate.
_RT_KEEP = 64
_RT_SLAVE_KEEP = 16
#: the rig's nodes that publish the master topics (simulated or replayed) and the estimate.
MASTERS = ('master_sim', 'master_replay')
OBSERVERS = ('ndob',)
SLAVES = ('slave_sim',)  # an external driver's slave state is exempt


class _Sample:
    """One received, validated sample: stamp (ns), arrays, arrival (steady ns)."""

    __slots__ = ('a', 'arrival_ns', 'b', 'count', 'stamp')

    def __init__(self, stamp: int, a: np.ndarray, b: np.ndarray | None, arrival_ns: int,
                 count: int = 0) -> None:
        self.stamp = stamp
        self.a = a
        self.b = b
        self.arrival_ns = arrival_ns
        self.count = count


class TtcNode(RigNode):
    """Publishes ``τ`` of (20) for the slave's effort controller.

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'ttc'
    params_type = TtcParams

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        p = self.params
        model = node_model(self.node_name, p, self.common)
        try:
            # the gains must suit the sample rate (16.8)
            validate_tracking_gains(p.p1, p.p2, model.n, self.h_s)
            self.controller = TrajectoryTrackingController(
                model, matrix(p.p1), matrix(p.p2), use_observer=p.use_observer,
                torque_limit_Nm=np.array(p.torque_limit_Nm))
        except CoreError as exc:
            raise ParamError(f'{self.get_name()}.p1/p2 = {list(p.p1)}/{list(p.p2)}: '
                             f'{exc}') from None
        n = self.n = self.controller.n
        self.limits = joint_limits(p, self.common.joints)
        self.source = p.master_acceleration_source
        self.timeout_ns = int(round(p.state_timeout_s * 1e9))
        self.master: _Sample | None = None
        self.slave: _Sample | None = None
        self.estimate: _Sample | None = None
        self._acc: dict[int, np.ndarray] = {}
        self._acc_keep = _ACC_KEEP if self.lockstep else _RT_KEEP
        self._masters: deque[_Sample] = deque(maxlen=_RT_KEEP)
        self._slaves: dict[int, _Sample] = {}
        self.pair: tuple[int, int] | None = None  # realtime: (slave, master) stamps of the
        self.pair_offset_max_ns = 0               # last command; the largest |offset|
        self._acc_latest: np.ndarray | None = None
        self._acc_arrival_ns = 0
        self._acc_received = 0
        self._master_received = 0
        self._filter = FilteredDerivative(n, p.accel_filter_hz)
        self._filter_out = np.zeros(n)
        self._last_command_stamp: int | None = None
        self.commanding = False
        self.commands = 0
        self.stale_reason = 'no samples yet'
        self._master_reader = JointStateReader(self.common.master_joints,
                                               required=('position', 'velocity'))
        self._slave_reader = JointStateReader(self.common.joints,
                                              required=('position', 'velocity'))
        self._est_reader = JointStateReader(self.common.joints, required=('effort',))
        self._master_stamps = StampCheck()
        self._slave_stamps = StampCheck()
        self._est_stamps = StampCheck()
        self._pub = self.create_publisher(Float64MultiArray, topics.SLAVE_COMMAND.name,
                                          pub_qos(topics.SLAVE_COMMAND))
        self._out = Float64ArrayWriter(Float64MultiArray, n, MultiArrayDimension)
        # Inputs count only when the rig tagged them; commands are tagged (nodes/auth.py).
        self.auth = NodeAuth(self)
        self._master_auth = self.auth.verifier(topics.MASTER_STATE.name)
        self._acc_auth = self.auth.verifier(topics.MASTER_ACCEL.name)
        self._est_auth = self.auth.verifier(topics.DISTURBANCE_ESTIMATE.name)
        self._slave_auth = self.auth.verifier(topics.SLAVE_STATE.name)

        def sub(topic: topics.Topic, msg_type: type, fn: Any) -> None:
            self.create_subscription(msg_type, topic.name, self.guarded(topic.name, fn),
                                     self.auth.qos(topic, lockstep=self.lockstep), raw=True)

        self.link_in: LinkedMasterInput | None = None  # the master across a link
        if p.link.enabled:
            self.link_in = LinkedMasterInput(self)
        else:
            sub(topics.MASTER_STATE, JointState, self._on_master_state)
            if self.source == 'topic':
                sub(topics.MASTER_ACCEL, Float64MultiArray, self._on_master_accel)
        sub(topics.SLAVE_STATE, JointState, self._on_slave_state)
        if p.use_observer:
            sub(topics.DISTURBANCE_ESTIMATE, JointState, self._on_estimate)

    # -- inputs --------------------------------------------------------------------------
    def _on_master_accel(self, data: bytes) -> None:
        labels, raw = parse_float64_multiarray(data)
        # an outsider's message is not counted: it is not the rig's k-th
        stamp = self.auth.check_array(self._acc_auth, labels, raw, MASTERS, data)
        count = self._acc_received
        self._acc_received += 1  # counted even if invalid: pairing is by arrival index
        qdd = vector(raw, self.n, 'data')
        self._acc_auth.accept(stamp)
        self._acc[count] = qdd
        if len(self._acc) > self._acc_keep:
            del self._acc[min(self._acc)]
        self._acc_latest = qdd
        self._acc_arrival_ns = time.monotonic_ns()
        if self.lockstep:
            self._try_lockstep()

    def _on_master_state(self, data: bytes) -> None:
        count = self._master_received
        self._master_received += 1  # counted even if invalid: pairing is by arrival index
        msg = parse_joint_state(data)
        try:
            self.auth.check_joint_state(self._master_auth, msg, MASTERS, data)
        except BadInputError:
            self._master_received -= 1  # an outsider's message is not the rig's k-th
            raise
        q, qd, _ = self._master_reader.read(msg)
        stamp = msg.stamp_ns
        self.check_stamp(self._master_stamps, stamp)
        self._master_stamps.accept(stamp)
        self._master_auth.accept(stamp)
        assert q is not None and qd is not None
        if self.source == 'differentiate':
            prev = self.master
            h_s = None if prev is None else (stamp - prev.stamp) / 1e9
            self._filter_out = self._filter.update(qd, h_s if h_s is not None else 1.0)
        self.master = _Sample(stamp, q, qd, time.monotonic_ns(), count)
        if self.lockstep:
            self._try_lockstep()
        else:
            self._masters.append(self.master)

    def _on_slave_state(self, data: bytes) -> None:
        stamp, q, qd, _ = self.take_joint_state(data, self._slave_reader, self._slave_stamps,
                                                self._slave_auth, SLAVES)
        assert q is not None and qd is not None
        norm = math.sqrt(float(q @ q + qd @ qd))
        if not norm <= self.params.max_state_norm:
            raise DivergenceError(
                f'slave state |[q, qdot]| = {norm:.6g} at t = '
                f'{self.t_of_stamp(stamp):.6f} s exceeds max_state_norm = '
                f'{self.params.max_state_norm} (q = {q.tolist()}, qdot = {qd.tolist()})')
        if self.limits is not None:  # a joint out of its (URDF) limits stops the run
            self.limits.check_c(self.t_of_stamp(stamp), tuple(q.tolist() + qd.tolist()))
        self.slave = _Sample(stamp, q, qd, time.monotonic_ns())
        if self.lockstep:
            self._try_lockstep()
        elif self.controller.use_observer:
            self._slaves[stamp] = self.slave  # waits for its estimate
            if len(self._slaves) > _RT_SLAVE_KEEP:
                del self._slaves[min(self._slaves)]
        else:
            self._try_realtime(self.slave)

    def _on_estimate(self, data: bytes) -> None:
        stamp, _, _, d_hat = self.take_joint_state(data, self._est_reader, self._est_stamps,
                                                   self._est_auth, OBSERVERS)
        assert d_hat is not None
        self.estimate = _Sample(stamp, d_hat, None, time.monotonic_ns())
        if self.lockstep:
            self._try_lockstep()
        else:
            s = self._slaves.get(stamp)
            if s is not None:
                self._try_realtime(s)

    # -- the command ---------------------------------------------------------------------
    def _acceleration(self, paired_count: int | None) -> np.ndarray | None:
        if self.source == 'topic':
            if paired_count is None:
                return self._acc_latest
            return self._acc.get(paired_count)
        if self.source == 'differentiate':
            return self._filter_out
        return np.zeros(self.n)

    def try_linked_step(self) -> None:
        """Lockstep over a link: command once the link's deliveries of the step, the slave
        sample and its estimate are in (nodes/master_link.py)."""
        s, li = self.slave, self.link_in
        assert li is not None
        if s is None or s.stamp == self._last_command_stamp or not li.ready(s.stamp):
            return
        ready, d_hat = self._estimate_at(s.stamp)
        if not ready:
            return
        self._command_linked(s, d_hat)
        self.step_done()

    def _estimate_at(self, stamp: int) -> tuple[bool, np.ndarray | None]:
        """(ready, d̂): whether the step at ``stamp`` may command, and the estimate it uses
        (None without the observer)."""
        if not self.controller.use_observer:
            return True, None
        e = self.estimate
        if e is None or e.stamp != stamp:
            return False, None
        return True, e.a

    def _command_linked(self, s: _Sample, d_hat: np.ndarray | None) -> None:
        assert self.link_in is not None
        q, qd, qdd = self.link_in.reference(s.stamp, s.a)
        self._command(s, _Sample(s.stamp, q, qd, s.arrival_ns), qdd, d_hat)

    def _try_lockstep(self) -> None:
        if self.link_in is not None:
            return self.try_linked_step()
        m, s = self.master, self.slave
        if m is None or s is None or m.stamp != s.stamp or s.stamp == self._last_command_stamp:
            return
        ready, d_hat = self._estimate_at(s.stamp)
        if not ready:
            return
        qdd_m = self._acceleration(m.count)
        if qdd_m is None:
            return
        self._command(s, m, qdd_m, d_hat)
        self.step_done()

    def _command(self, s: _Sample, m: _Sample, qdd_m: np.ndarray,
                 d_hat: np.ndarray | None) -> None:
        """Compute and publish ``τ``, tagged with the slave sample's stamp (the lockstep
        step; in realtime one command per slave sample, so the tags' stamps increase)."""
        assert s.b is not None and m.b is not None  # states carry (q, q̇)
        # the component form straight (core/linalg.py), as controller.torque converts
        tau = self.controller.torque_c(
            tuple(s.a.tolist()), tuple(s.b.tolist()), tuple(m.a.tolist()),
            tuple(m.b.tolist()), tuple(np.asarray(qdd_m, dtype=float).tolist()),
            None if d_hat is None else tuple(d_hat.tolist()))
        if not math.isfinite(sum_sq(tau)):
            raise DivergenceError(f'torque {list(tau)} N m at t = '
                                  f'{self.t_of_stamp(s.stamp):.6f} s is not finite')
        out = self._out
        out.write(tau)
        self.auth.tag_array(topics.SLAVE_COMMAND.name, out, s.stamp)
        self._pub.publish(out.serialized())
        self._last_command_stamp = s.stamp
        self.commands += 1
        if not self.commanding:
            self.commanding = True
            if self.commands > 1:
                self.get_logger().info('commanding again: fresh samples')  # type: ignore[no-untyped-call]

    def _stale(self, now_stamp: int) -> str | None:
        limit = self.params.state_timeout_s
        checks = [('slave/joint_states', self.slave)]
        if self.link_in is None:  # across a link the receiver's hold covers a silent master
            checks.insert(0, ('master/joint_states', self.master))
        if self.controller.use_observer:
            checks.append(('ndob/disturbance_estimate', self.estimate))
        for name, sample in checks:
            if sample is None:
                return f'no {name} received yet'
            age = (now_stamp - sample.stamp) / 1e9
            if age > limit:
                return f'{name} is {age:.3f} s old (> state_timeout_s = {limit} s)'
        if self.link_in is None and self.source == 'topic' and self._acc_latest is None:
            return 'no master/joint_accelerations received yet'
        return None

    # -- realtime ------------------------------------------------------------------------
    def _try_realtime(self, s: _Sample) -> None:
        """Command for slave sample ``s`` (newer than the last one commanded), with the
        master sample nearest to it in time."""
        last = self._last_command_stamp
        if last is not None and s.stamp <= last:
            return  # an older sample whose estimate came late: a newer one was commanded
        if not self._check_fresh(self.ros_now_ns()):
            return
        if self.link_in is not None:
            self.stats.age(time.monotonic_ns() - s.arrival_ns)
            self._command_linked(s, None if self.estimate is None or not
                                 self.controller.use_observer else self.estimate.a)
            return
        if not self._masters:
            return
        m = min(self._masters, key=lambda x: abs(x.stamp - s.stamp))
        qdd_m = self._acceleration(m.count if self.source == 'topic' else None)
        if qdd_m is None:  # its acceleration is gone: the newest one
            qdd_m = self._acc_latest
        assert qdd_m is not None
        self.stats.age(time.monotonic_ns() - s.arrival_ns)
        d_hat = None
        if self.controller.use_observer:
            assert self.estimate is not None
            d_hat = self.estimate.a
        self._command(s, m, qdd_m, d_hat)
        self.pair = (s.stamp, m.stamp)
        self.pair_offset_max_ns = max(self.pair_offset_max_ns, abs(m.stamp - s.stamp))
        for stamp in [x for x in self._slaves if x <= s.stamp]:
            del self._slaves[stamp]

    def _check_fresh(self, now_ns: int) -> bool:
        reason = self._stale(now_ns)
        if reason is None:
            self.stale_reason = ''
            return True
        if self.commanding:
            self.count('stale_stops')
            self.get_logger().warning(f'stopped commanding: {reason}')  # type: ignore[no-untyped-call]
        self.commanding = False
        self.stale_reason = reason
        return False

    def on_tick(self, stamp_ns: int, prev_ns: int | None, steady_ns: int) -> None:
        # Commands are event-driven; the timer notices inputs that stopped coming.
        self._check_fresh(stamp_ns)

    def check_live_params(self, values: dict[str, Any]) -> None:
        c = self.controller
        validate_tracking_gains(values.get('p1', c.p1), values.get('p2', c.p2), c.n,
                                self.h_s)  # suits the rate (16.8)
        if self.link_in is not None:
            self.link_in.check_mode(values)

    def apply_live_params(self, values: dict[str, Any]) -> None:
        c = self.controller
        c.set_gains(values.get('p1', c.p1), values.get('p2', c.p2))
        if self.link_in is not None:
            self.link_in.set_mode(values)

    def diagnostic_values(self) -> dict[str, str]:
        out = {'commands': str(self.commands), 'commanding': str(self.commanding).lower(),
               'acceleration_source': self.source, **self.auth.diagnostic_values()}
        if self.link_in is not None:
            out.update(self.link_in.diagnostic_values())
        if not self.commanding and self.stale_reason:
            out['not_commanding_because'] = self.stale_reason
        if self.pair is not None:
            out['pair_slave_stamp'] = f'{self.pair[0] / 1e9:.9f}'
            out['pair_master_stamp'] = f'{self.pair[1] / 1e9:.9f}'
            out['pair_offset_us'] = f'{(self.pair[1] - self.pair[0]) / 1e3:.1f}'
            out['pair_offset_max_us'] = f'{self.pair_offset_max_ns / 1e3:.1f}'
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(TtcNode, args)


if __name__ == '__main__':
    sys.exit(main())
