"""``slave_sim``: the simulated *true* slave plant, with the ros2_control interface of a real
driver (``joint_state_broadcaster`` -> ``slave/joint_states``, a ``JointGroupEffortController``
``effort_controller`` <- ``slave/effort_controller/commands``) and a driver's safety:
non-finite or wrong-size commands are ignored (as ros2_control forward controllers do), the
applied torque is saturated per joint at ``torque_limit_Nm``, and in realtime a command
watchdog applies ``-watchdog_damping * q̇`` (a brake by default; 0 gives zero torque) when
no valid command came for ``command_timeout_s``. The injected disturbance ``d(t)`` is
published on ``slave/disturbance`` for evaluation only.

Lockstep: on ``/clock`` k = 0 the initial state (effort 0) and ``d(t_0)`` are published. Each
valid command ``τ_k`` (in the order of the ``joints`` parameter) is saturated to
``τ_applied``, the arm steps over ``[t_k, t_{k+1}]`` with it held (RK4), and, for
``k + 1 <= N``, state k+1 (effort = ``τ_applied``, stamp ``t_{k+1}``) and ``d(t_{k+1})`` are
published. Realtime: each tick steps over the true time since the previous tick (ROS
clock) with the torque held since then, publishes the state stamped with the tick's ROS time
(and ``d`` at its scenario time), then picks the torque for the next period from the latest
command (or the watchdog).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..core.errors import DivergenceError
from ..core.linalg import clip_c
from ..core.plant import SimulatedArm
from ..core.simulation import saturate
from ..params import SlaveSimParams
from ..scenario import build_disturbance, node_model
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import (
    BadInputError,
    JointStateWriter,
    Values,
    components,
    parse_float64_multiarray,
    sum_sq,
    vector,
)
from .qos import pub_qos

#: the rig's node that publishes commands.
COMMANDERS = ('ttc',)


class SlaveSimNode(RigNode):
    """The slave arm (:class:`~teleop_ndob_ros.core.plant.SimulatedArm`, ``torque``, with
    ``d(t)``).

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'slave_sim'
    params_type = SlaveSimParams

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        p = self.params
        model = node_model(self.node_name, p, self.common)
        self.disturbance = build_disturbance(p, model)
        self.arm = SimulatedArm(model, np.array(p.q0_rad), np.array(p.qd0_rad_s),
                                substeps=p.substeps, disturbance=self.disturbance)
        n = self.n = self.arm.n
        self.torque_limit = np.array(p.torque_limit_Nm, dtype=float)
        self._limit_c = tuple(self.torque_limit.tolist())
        self.damping = np.array(p.watchdog_damping_Nms_per_rad, dtype=float)
        self.timeout_ns = int(round(p.command_timeout_s * 1e9))
        self.k: int | None = None  # the sample last published
        #: torque applied over the current period (lockstep: component form)
        self.tau_held: Any = np.zeros(n)
        self._cmd: np.ndarray | None = None
        self._cmd_arrival_ns = 0
        self.watchdog_active = False
        self.commands_applied = 0
        self.samples = 0  # realtime: states published
        # Commands count only when the rig's ttc tagged them (nodes/auth.py, issue 16.6).
        self.auth = NodeAuth(self)
        self._cmd_auth = self.auth.verifier(topics.SLAVE_COMMAND.name)
        self._state_pub = self.create_publisher(JointState, topics.SLAVE_STATE.name,
                                                pub_qos(topics.SLAVE_STATE))
        self._dist_pub = self.create_publisher(JointState, topics.DISTURBANCE.name,
                                               pub_qos(topics.DISTURBANCE))
        self._state_out = JointStateWriter(JointState, self.common.joints)
        self._dist_out = JointStateWriter(JointState, self.common.joints, fields=('effort',))
        self.create_subscription(Float64MultiArray, topics.SLAVE_COMMAND.name,
                                 self.guarded(topics.SLAVE_COMMAND.name, self._on_command),
                                 self.auth.qos(topics.SLAVE_COMMAND, lockstep=self.lockstep),
                                 raw=True)

    def _publish(self, k: int, effort: np.ndarray) -> None:
        self._publish_at(self.stamp_of(k), self.t_of(k), effort)
        self.k = k

    def _publish_at(self, stamp: int, t: float, effort: Values) -> None:
        # the component form straight (core/linalg.py): what the array API converts to
        xc, n = self.arm.xc, self.n
        if not math.isfinite(sum_sq(xc)):  # NaN/inf (or overflow) anywhere
            raise DivergenceError(f'slave state went non-finite at t = {t:.6f} s: '
                                  f'x = {list(xc)}')
        d = self.arm.disturbance_now_c(t)  # d(t, q): an end-effector wrench depends on q
        if not math.isfinite(sum_sq(d)):
            raise DivergenceError(f'disturbance profile gave {list(d)} N m at t = '
                                  f'{t:.6f} s: expected finite values')
        out = self._state_out
        out.write(stamp, xc[:n], xc[n:], effort)
        self.auth.tag_joint_state(topics.SLAVE_STATE.name, out, stamp)
        self._state_pub.publish(out.serialized())
        self._dist_out.write(stamp, effort=d)
        self._dist_pub.publish(self._dist_out.serialized())

    # -- lockstep ------------------------------------------------------------------------
    def on_clock_step(self, k: int) -> None:
        if k == 0 and self.k is None:
            self._publish(0, np.zeros(self.n))

    def _on_command(self, data: bytes) -> None:
        # The command is in `joints` order, the order this node works in: no reordering.
        labels, raw = parse_float64_multiarray(data)
        stamp = self.auth.check_array(self._cmd_auth, labels, raw, COMMANDERS, data)
        if not self.lockstep:
            self._cmd = vector(raw, self.n, 'data')
            self._cmd_auth.accept(stamp)
            self._cmd_arrival_ns = time.monotonic_ns()
            return
        tau = components(raw, self.n, 'data')
        self._cmd_auth.accept(stamp)
        k = self.k
        if k is None:
            raise BadInputError('data', 'not_started',
                           'data: a command before the first state (sample 0) was published')
        if k >= self.n_steps:
            return  # the run is complete: the last command is not applied
        # saturate and step in component form (what saturate and arm.step compute)
        self.tau_held = clip_c(tau, self._limit_c)
        self.arm.step_c(self.t_of(k), self.tau_held, self.h_s)
        self.commands_applied += 1
        self._publish(k + 1, self.tau_held)
        self.step_done()

    # -- realtime ------------------------------------------------------------------------
    def on_tick(self, stamp_ns: int, prev_ns: int | None, now_ns: int) -> None:
        if prev_ns is not None:
            # the true elapsed time, in steps of about one period (a late tick is not one
            # long RK4 step)
            h_s = (stamp_ns - prev_ns) / 1e9
            m = max(1, round(h_s / self.h_s))
            t0 = self.t_at(prev_ns)
            for i in range(m):
                if self.watchdog_active and i:  # the brake acts on the current velocity: a
                    # held -b q̇ over a late tick is an unstable feedback on a light joint
                    self.tau_held = saturate(-self.damping * self.arm.qd, self.torque_limit)
                self.arm.step(t0 + i * h_s / m, self.tau_held, h_s / m)
        self._publish_at(stamp_ns, self.t_at(stamp_ns), self.tau_held)
        self.samples += 1
        fresh = self._cmd is not None and now_ns - self._cmd_arrival_ns <= self.timeout_ns
        if fresh:
            assert self._cmd is not None
            self.stats.age(now_ns - self._cmd_arrival_ns)
            tau = self._cmd
            if self.watchdog_active:
                self.watchdog_active = False
                if self.counters.get('watchdog_trips'):
                    self.get_logger().info('watchdog: commands are back; applying them again')  # type: ignore[no-untyped-call]
        else:
            tau = -self.damping * self.arm.qd
            if not self.watchdog_active and self._cmd is not None:
                self.count('watchdog_trips')
                self.get_logger().warning(  # type: ignore[no-untyped-call]
                    f'watchdog: no valid command for {self.params.command_timeout_s} s; '
                    f'applying -{self.damping.tolist()} * qdot')
            self.watchdog_active = True
        self.tau_held = saturate(tau, self.torque_limit)
        self.commands_applied += int(fresh)

    def diagnostic_values(self) -> dict[str, str]:
        return {'sample': str(self.k if self.lockstep else self.samples),
                'commands_applied': str(self.commands_applied),
                'watchdog_active': str(self.watchdog_active).lower(),
                **self.auth.diagnostic_values()}


def main(args: list[str] | None = None) -> int:
    return run_node(SlaveSimNode, args)


if __name__ == '__main__':
    sys.exit(main())
