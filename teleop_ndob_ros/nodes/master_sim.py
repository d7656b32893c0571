"""``master_sim``: the simulated master arm, driven by the human force only (``τ = Jᵀ F_H``,
no motor torque; docs/equations.md erratum for eq. 6).

Lockstep, on the k-th ``human/force`` message ``F_k``: for k > 0 the arm moves from ``t_{k-1}``
to ``t_k`` with the force ramped ``F_{k-1} -> F_k`` (first-order hold, exactly as
:func:`~teleop_ndob_ros.core.simulation.simulate_discrete`); then ``q̈_m = acceleration(t_k,
F_k)`` is published on ``master/joint_accelerations`` and the state on
``master/joint_states`` (effort = ``Jᵀ F_k``, stamp ``t_k``). Realtime: each tick moves the
arm over the true time since the previous tick (ROS clock), the force ramped from the one
used then to the latest received (zero before any), and stamps with the tick's ROS time.

With a real slave (``start_from_slave``, set by ``run --slave external``) the arm starts
where the slave is: nothing is published until the first valid ``slave/joint_states``
sample, whose ``q, q̇`` (in ``joints`` order, matched by name) become the initial state, so
the TTC's first command is no jump. With ``home`` (``run --home``) the master first leads
the slave from there to ``home_q_rad`` along :class:`~teleop_ndob_ros.core.homing.HomingMove`
(peak speed ``home_speed_rad_s``, the human force ignored, effort 0), then starts
tele-operation at rest at the home pose.

Bilateral (``feedback.enabled``, docs/bilateral.md): the master also gets the joint torque
``τ_h + τ_fb`` held over each period, as
:func:`~teleop_ndob_ros.core.simulation.run_loop` applies it: ``τ_h`` the operator's
impedance (``human/felt_torque`` = ``-τ_h`` from ``human_force``), ``τ_fb`` from
:meth:`~teleop_ndob_ros.core.bilateral.BilateralMaster.feedback` on the slave's estimate
``ndob/feedback_estimate`` and state ``slave/joint_states`` over the slave→master path:
with ``link.enabled`` and ``feedback.over_link`` the link's model (its parameters under
``link.*``, seed ``link.seed + 1``), sent and read at the sample stamps as the ``link`` node
does and as the offline loop does; otherwise loopback, delayed ``feedback.delay_steps``
samples; TDPA per joint on the master side. Lockstep, sample k:
the state at ``t_k`` is published as soon as the arm is there (it does not depend on the
torques of sample k); once ``-τ_h,k``, ``d̂_k`` and the slave's sample k are in, ``q̈_m,k``
follows on ``master/joint_accelerations`` (the ttc pairs the two by count), with ``τ_fb``
and the TDPA's ``W``, ``α``, dissipated energy on their topics (topics.BILATERAL_TOPICS).
Realtime: each tick uses the newest of each (zero before the first). ``feedback.gain`` is
live.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import topics
from ..core.bilateral import BilateralMaster, FeedbackSetup
from ..core.errors import CoreError, DivergenceError
from ..core.homing import HomingMove
from ..core.plant import SimulatedArm
from ..params import LinkParams, MasterSimParams, ParamError
from ..scenario import feedback_link, node_model, task_dim
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import (
    Float64ArrayWriter,
    JointStateReader,
    JointStateWriter,
    StampCheck,
    Values,
    parse_float64_array,
    parse_float64_multiarray,
    parse_joint_state,
    sum_sq,
    vector,
)
from .parameters import declare_params
from .qos import pub_qos, sub_qos

#: the rig's publishers of the bilateral inputs (an outsider's message is rejected)
OBSERVERS = ('ndob',)
SLAVES = ('slave_sim',)
HUMANS = ('human_force',)


class MasterSimNode(RigNode):
    """The master arm (:class:`~teleop_ndob_ros.core.plant.SimulatedArm`, ``tip_force``).

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'master_sim'
    params_type = MasterSimParams

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.arm = SimulatedArm(node_model(self.node_name, p, self.common),
                                np.array(p.q0_rad), np.array(p.qd0_rad_s),
                                substeps=p.substeps, input_kind='tip_force')
        n = self.n = self.arm.n
        #: components of human/force: rows of the master's Jacobian (2 for the paper arm, 3
        #: for a URDF arm's xyz force, 6 for a wrench, n for joint torques)
        self.force_dim = task_dim(self.arm.model)
        self.k: int | None = None  # lockstep: the sample last published
        self.last_ns: int | None = None  # the stamp last published
        self.published = 0
        self._force_prev: np.ndarray | None = None
        self._force_latest: np.ndarray | None = None
        self._force_arrival_ns = 0
        #: 'waiting' for the slave's first sample, 'homing', or 'teleop'
        self.phase = 'waiting' if (p.start_from_slave or p.home) else 'teleop'
        self.homing: HomingMove | None = None
        self._home_t0 = 0.0
        self._pending_force: np.ndarray | None = None
        self._acc_pub = self.create_publisher(Float64MultiArray, topics.MASTER_ACCEL.name,
                                              pub_qos(topics.MASTER_ACCEL))
        self._state_pub = self.create_publisher(JointState, topics.MASTER_STATE.name,
                                                pub_qos(topics.MASTER_STATE))
        self._acc_out = Float64ArrayWriter(Float64MultiArray, n, MultiArrayDimension)
        self.auth = NodeAuth(self)  # tags both master topics for the ttc (nodes/auth.py)
        self._state_out = JointStateWriter(JointState, self.common.master_joints)
        self.create_subscription(Float64MultiArray, topics.HUMAN_FORCE.name,
                                 self.guarded(topics.HUMAN_FORCE.name, self._on_force),
                                 sub_qos(topics.HUMAN_FORCE), raw=True)
        self._slave_sub = None
        self.bilateral: BilateralMaster | None = None
        if p.feedback.enabled:
            self._init_feedback(self.arm.model)
        if self.phase == 'waiting':
            self._slave_reader = JointStateReader(self.common.joints,
                                                  required=('position', 'velocity'))
            self._slave_sub = self.create_subscription(
                JointState, topics.SLAVE_STATE.name,
                self.guarded(topics.SLAVE_STATE.name, self._on_slave_state),
                sub_qos(topics.SLAVE_STATE), raw=True)

    # -- bilateral -----------------------------------------------------------------------
    def _init_feedback(self, model: Any) -> None:
        p = self.params
        fb = p.feedback
        if p.start_from_slave or p.home:
            raise ParamError(f'{self.get_name()}.feedback.enabled: the operator model holds '
                             'the path from q0_rad; expected neither start_from_slave nor '
                             'home with force feedback')
        # the slave→master path: the rig's link (the runner writes its parameters under
        # link.*), read at the sample stamps as the link node reads its own, or loopback
        lp = declare_params(self, LinkParams, prefix='link.', section='link')
        link, seed = feedback_link(fb, lp)
        try:
            setup = FeedbackSetup(gain=fb.gain, delay_steps=fb.delay_steps, tdpa=fb.tdpa,
                                  space=fb.space, link=link, link_seed=seed)
        except CoreError as exc:
            raise ParamError(f'{self.get_name()}.feedback: {exc}') from None
        # the arms are kinematically identical: the slave's Jacobian (task space) is the
        # master model's; the record goes to the topics, not to a log
        self.bilateral = BilateralMaster(setup, None, self.n, self.grid, master=model,
                                         slave=model, keep_log=False)
        self._fb_k = 0  # realtime: ticks with feedback so far
        #: newest inputs, (stamp, values): d̂ and the slave state (Vec), -τ_h (array)
        self._est: tuple[int, tuple[float, ...]] | None = None
        self._slave_x: tuple[int, tuple[float, ...]] | None = None
        self._felt: tuple[int, np.ndarray] | None = None
        self._fb_pending: tuple[int, float, int, np.ndarray] | None = None  # k, t, stamp, F
        self._est_reader = JointStateReader(self.common.joints, required=('effort',))
        self._fbs_reader = JointStateReader(self.common.joints,
                                            required=('position', 'velocity'))
        self._est_stamps, self._fbs_stamps = StampCheck(), StampCheck()
        self._est_auth = self.auth.verifier(topics.FEEDBACK_ESTIMATE.name)
        self._fbs_auth = self.auth.verifier(topics.SLAVE_STATE.name)
        self._felt_auth = self.auth.verifier(topics.HUMAN_FELT.name)
        self._fb_pubs = {t.name: self.create_publisher(Float64MultiArray, t.name, pub_qos(t))
                         for t in topics.BILATERAL_TOPICS if t is not topics.HUMAN_FELT}
        self._fb_out = Float64ArrayWriter(Float64MultiArray, self.n, MultiArrayDimension)
        for topic, msg_type, fn in (
                (topics.FEEDBACK_ESTIMATE, JointState, self._on_estimate),
                (topics.SLAVE_STATE, JointState, self._on_feedback_slave),
                (topics.HUMAN_FELT, Float64MultiArray, self._on_felt)):
            self.create_subscription(msg_type, topic.name, self.guarded(topic.name, fn),
                                     self.auth.qos(topic, lockstep=self.lockstep), raw=True)

    def _on_estimate(self, data: bytes) -> None:
        stamp, _, _, d_hat = self.take_joint_state(data, self._est_reader, self._est_stamps,
                                                   self._est_auth, OBSERVERS)
        assert d_hat is not None
        self._est = (stamp, tuple(d_hat.tolist()))
        self._try_feedback()

    def _on_feedback_slave(self, data: bytes) -> None:
        stamp, q, qd, _ = self.take_joint_state(data, self._fbs_reader, self._fbs_stamps,
                                                self._fbs_auth, SLAVES)
        assert q is not None and qd is not None
        self._slave_x = (stamp, tuple(q.tolist() + qd.tolist()))
        self._try_feedback()

    def _on_felt(self, data: bytes) -> None:
        labels, raw = parse_float64_multiarray(data)
        stamp = self.auth.check_array(self._felt_auth, labels, raw, HUMANS, data)
        felt = vector(raw, self.n, 'data')
        self._felt_auth.accept(stamp)
        # untagged (no run key): the sample just published, the one it answers
        self._felt = (stamp if stamp is not None else (self.last_ns or 0), felt)
        self._try_feedback()

    def _try_feedback(self) -> None:
        """Lockstep: sample k's acceleration once its three bilateral inputs are in."""
        pend = self._fb_pending
        if pend is None:
            return
        k, t, stamp, force = pend
        ins = (self._est, self._slave_x, self._felt)
        if any(x is None or x[0] != stamp for x in ins):
            return
        self._fb_pending = None
        self._apply_feedback(k)
        self._publish_accel(stamp, self.arm.acceleration_c(t, tuple(force.tolist())), t)
        self.step_done()

    def _apply_feedback(self, k: int, now_ns: int | None = None) -> None:
        """Set the joint torque ``τ_h + τ_fb`` held from now on, and publish ``τ_fb`` and the
        TDPA energies (core/bilateral.py, the loop's own calls)."""
        bil = self.bilateral
        assert bil is not None
        n = self.n
        zero = (0.0,) * n
        d_hat = zero if self._est is None else self._est[1]
        x_s = zero * 2 if self._slave_x is None else self._slave_x[1]
        tau_h = zero if self._felt is None else tuple((-self._felt[1]).tolist())
        # the link's time: lockstep the sample stamp (k periods), realtime the tick's
        tau_fb = bil.feedback(k, self.arm.xc, x_s, d_hat,
                              now_ns=None if self.lockstep else now_ns)
        self.arm.joint_torque_c = bil.combine(tau_h, tau_fb)
        stamp = self.stamp_of(k) if self.lockstep else (self.last_ns or 0)
        W, alpha, e_pc = bil.energies()
        for topic, values in ((topics.FEEDBACK_TORQUE, tau_fb), (topics.TDPA_ENERGY, W),
                              (topics.TDPA_DAMPING, alpha), (topics.TDPA_DISSIPATED, e_pc)):
            msg = self._fb_out.write(np.asarray(values, dtype=float))
            self.auth.tag_array(topic.name, self._fb_out, stamp)
            self._fb_pubs[topic.name].publish(msg)

    # -- the slave's first sample ----------------------------------------------------------
    def _on_slave_state(self, data: bytes) -> None:
        if self.phase != 'waiting':
            return
        q, qd, _ = self._slave_reader.read(parse_joint_state(data))
        assert q is not None and qd is not None
        p = self.params
        if p.home:
            self.homing = HomingMove(q, p.home_q_rad, p.home_speed_rad_s)
            self.arm.x = np.concatenate([q, np.zeros(self.n)])
            self.phase = 'homing'
            self.get_logger().info(  # type: ignore[no-untyped-call]
                f'homing: slave at {np.round(q, 4).tolist()} rad; to {list(p.home_q_rad)} rad '
                f'in {self.homing.duration_s:.2f} s (peak {p.home_speed_rad_s} rad/s)')
        else:
            self.arm.x = np.concatenate([q, qd])
            self.phase = 'teleop'
            self.get_logger().info(f'starting where the slave is: q = '  # type: ignore[no-untyped-call]
                                   f'{np.round(q, 4).tolist()} rad, qdot = '
                                   f'{np.round(qd, 4).tolist()} rad/s')
        if self.lockstep and self._pending_force is not None:
            force, self._pending_force = self._pending_force, None
            self._advance_k(0 if self.k is None else self.k + 1, force)
            self.step_done()

    # -- lockstep ------------------------------------------------------------------------
    def _on_force(self, data: bytes) -> None:
        force = vector(parse_float64_array(data), self.force_dim, 'data')
        if self.lockstep:
            if self.phase == 'waiting':
                self._pending_force = force  # advanced once the slave's first sample came
                return
            self._advance_k(0 if self.k is None else self.k + 1, force)
            if self.bilateral is None:
                self.step_done()  # bilateral: once the acceleration is out (_try_feedback)
        else:
            self._force_latest = force
            self._force_arrival_ns = time.monotonic_ns()

    def _advance_k(self, k: int, force: np.ndarray) -> None:
        """Lockstep: move to sample ``k`` under the force ramped from the previous one to
        ``force``, then publish acceleration and state at ``t_k``."""
        t = self.t_of(k)
        if self.phase == 'homing':
            self._home_step(t, self.stamp_of(k))
        else:
            fc = tuple(force.tolist())  # component form (core/linalg.py): what arm.step uses
            if self.k is not None and self._force_prev is not None:
                self.arm.step_c(self.t_of(self.k), tuple(self._force_prev.tolist()),
                                self.grid.t_of(k - self.k), fc)
            if self.bilateral is not None:  # the state now, the acceleration with sample
                stamp = self.stamp_of(k)    # k's torques (_try_feedback)
                self._publish_state_only(stamp, self.arm.input_torque_c(fc), t)
                self._fb_pending = (k, t, stamp, force)
                self._try_feedback()
            else:
                self._publish(t, self.stamp_of(k), force)
        self._force_prev = force
        self.k = k

    # -- realtime ------------------------------------------------------------------------
    def on_tick(self, stamp_ns: int, prev_ns: int | None, steady_ns: int) -> None:
        if self.phase == 'waiting':
            return
        force = self._force_latest
        if force is None:
            force = self._force_prev if self._force_prev is not None else np.zeros(self.force_dim)
        else:
            self.stats.age(steady_ns - self._force_arrival_ns)
        t = self.t_at(stamp_ns)
        if self.phase == 'homing':
            self._home_step(t, stamp_ns)
        else:
            last = self.last_ns
            if last is not None and self._force_prev is not None:
                self._integrate(self.t_at(last), (stamp_ns - last) / 1e9, force)
            if self.bilateral is not None:  # the newest inputs, held until the next tick
                self._apply_feedback(self._fb_k, stamp_ns)
                self._fb_k += 1
            self._publish(t, stamp_ns, force)
        self._force_prev = force

    def _integrate(self, t0: float, h_s: float, force: np.ndarray) -> None:
        # The true elapsed time, in steps of about one period (a late tick is not one long
        # RK4 step), the force ramped linearly over the whole interval.
        assert self._force_prev is not None
        m = max(1, round(h_s / self.h_s))
        f0 = self._force_prev
        for i in range(m):
            a, b = i / m, (i + 1) / m
            self.arm.step(t0 + a * h_s, f0 + a * (force - f0), h_s / m, f0 + b * (force - f0))

    # -- both ----------------------------------------------------------------------------
    def _home_step(self, t: float, stamp_ns: int) -> None:
        assert self.homing is not None
        if self.last_ns is None:
            self._home_t0 = t
        q, qd, qdd = self.homing.sample(t - self._home_t0)
        self.arm.x = np.concatenate([q, qd])
        self._publish_state(stamp_ns, qdd, np.zeros(self.n), t)
        if t - self._home_t0 >= self.homing.duration_s:
            self.phase = 'teleop'  # at rest at the goal: the arm integrates from here
            self.get_logger().info(f'homing done at t = {t:.3f} s: tele-operation starts')  # type: ignore[no-untyped-call]

    def _publish(self, t: float, stamp_ns: int, force: np.ndarray) -> None:
        fc = tuple(force.tolist())  # component form (core/linalg.py), as the array API does
        qdd = self.arm.acceleration_c(t, fc)
        self._publish_state(stamp_ns, qdd, self.arm.input_torque_c(fc), t)

    def _publish_state(self, stamp_ns: int, qdd: Values, effort: Values, t: float) -> None:
        self._publish_accel(stamp_ns, qdd, t)
        self._publish_state_only(stamp_ns, effort, t)

    def _publish_accel(self, stamp_ns: int, qdd: Values, t: float) -> None:
        xc = self.arm.xc
        if not math.isfinite(sum_sq(xc, qdd)):  # NaN/inf (or overflow) anywhere
            raise DivergenceError(f'master state went non-finite at t = {t:.6f} s: '
                                  f'x = {list(xc)}, qdd = {list(qdd)}')
        self._acc_out.write(qdd)
        self.auth.tag_array(topics.MASTER_ACCEL.name, self._acc_out, stamp_ns)
        self._acc_pub.publish(self._acc_out.serialized())

    def _publish_state_only(self, stamp_ns: int, effort: Values, t: float) -> None:
        xc, n = self.arm.xc, self.n
        if not math.isfinite(sum_sq(xc)):
            raise DivergenceError(f'master state went non-finite at t = {t:.6f} s: x = {xc}')
        self._state_out.write(stamp_ns, xc[:n], xc[n:], effort)
        self.auth.tag_joint_state(topics.MASTER_STATE.name, self._state_out, stamp_ns)
        self._state_pub.publish(self._state_out.serialized())
        self.last_ns = stamp_ns
        self.published += 1

    def check_live_params(self, values: dict[str, Any]) -> None:
        if 'feedback.gain' in values:
            if self.bilateral is None:
                raise ParamError(f'{self.get_name()}.feedback.gain = {values["feedback.gain"]}: '
                                 'no force feedback in this run (feedback.enabled is false)')
            # FeedbackSetup's own check (OutOfRangeError naming K_f and the range)
            FeedbackSetup(gain=values['feedback.gain'])

    def apply_live_params(self, values: dict[str, Any]) -> None:
        if 'feedback.gain' in values and self.bilateral is not None:
            self.bilateral.set_gain(values['feedback.gain'])

    def diagnostic_values(self) -> dict[str, str]:
        out = {'sample': str(self.k), 'phase': self.phase,
               'published': str(self.published), **self.auth.diagnostic_values()}
        if self.homing is not None:
            out['homing_duration_s'] = f'{self.homing.duration_s:.3f}'
        if self.bilateral is not None:
            out['feedback_gain'] = repr(self.bilateral.setup.gain)
            m = self.bilateral.link
            out['feedback_path'] = 'loopback' if m is None else 'link'
            if m is not None:  # the slave→master direction's own counts
                out.update({f'feedback_link.{k}': str(v) for k, v in (
                    ('sent', m.sent), ('lost', m.lost), ('delivered', m.delivered),
                    ('in_flight', m.in_flight))})
        out.update({f'rejected_live.{k}': str(v) for k, v in self.live_rejected.items()})
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(MasterSimNode, args)


if __name__ == '__main__':
    sys.exit(main())
