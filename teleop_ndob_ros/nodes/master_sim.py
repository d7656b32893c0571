"""``master_sim``: the simulated master arm, driven by the human force only (``τ = Jᵀ F_H``,
no motor torque; NOTES.md erratum for eq. 6).

Lockstep, on the k-th ``human/force`` message ``F_k``: for k > 0 the arm moves from ``t_{k-1}``
to ``t_k`` with the force ramped ``F_{k-1} -> F_k`` (first-order hold, exactly as
:func:`~teleop_ndob_ros.core.simulation.simulate_discrete`); then ``q̈_m = acceleration(t_k,
F_k)`` is published on ``master/joint_accelerations`` and the state on
``master/joint_states`` (effort = ``Jᵀ F_k``, stamp ``t_k``). Realtime: each tick ramps from
the force used at the previous tick to the latest one received (zero before any).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import topics
from ..core.errors import DivergenceError
from ..core.plant import SimulatedArm
from ..params import MasterSimParams
from ..scenario import arm
from .auth import NodeAuth
from .common import RigNode, run_node
from .convert import Float64ArrayWriter, JointStateWriter, parse_float64_array, vector
from .qos import pub_qos, sub_qos


class MasterSimNode(RigNode):
    """The master arm (:class:`~teleop_ndob_ros.core.plant.SimulatedArm`, ``tip_force``).

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'master_sim'
    params_type = MasterSimParams

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.arm = SimulatedArm(arm(p.arm), np.array(p.q0_rad), np.array(p.qd0_rad_s),
                                substeps=p.substeps, input_kind='tip_force')
        n = self.arm.n
        self.k: int | None = None  # the sample last published
        self._force_prev: np.ndarray | None = None
        self._force_latest: np.ndarray | None = None
        self._force_arrival_ns = 0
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

    def _on_force(self, data: bytes) -> None:
        force = vector(parse_float64_array(data), 2, 'data')
        if self.lockstep:
            self._advance(0 if self.k is None else self.k + 1, force)
            self.step_done()
        else:
            self._force_latest = force
            self._force_arrival_ns = time.monotonic_ns()

    def _advance(self, k: int, force: np.ndarray) -> None:
        """Move to sample ``k`` under the force ramped from the previous one to ``force``,
        then publish acceleration and state at ``t_k``."""
        t = self.t_of(k)
        if self.k is not None and self._force_prev is not None:
            h_s = ((k - self.k) * self.period_ns) / 1e9
            self.arm.step(self.t_of(self.k), self._force_prev, h_s, force)
        qdd = self.arm.acceleration(t, force)
        x = self.arm.x
        if not math.isfinite(float(x @ x + qdd @ qdd)):  # NaN/inf (or overflow) anywhere
            raise DivergenceError(f'master state went non-finite at t = {t:.6f} s: x = '
                                  f'{self.arm.x.tolist()}, qdd = {qdd.tolist()}')
        stamp = self.stamp_of(k)
        acc = self._acc_out.write(qdd)
        self.auth.tag_array(topics.MASTER_ACCEL.name, self._acc_out, stamp)
        self._acc_pub.publish(acc)
        state = self._state_out.write(stamp, self.arm.q, self.arm.qd,
                                      self.arm.input_torque(force))
        self.auth.tag_joint_state(topics.MASTER_STATE.name, self._state_out, stamp)
        self._state_pub.publish(state)
        self._force_prev = force
        self.k = k

    def on_tick(self, k: int, k_prev: int | None, now_ns: int) -> None:
        force = self._force_latest
        if force is None:
            force = self._force_prev if self._force_prev is not None else np.zeros(2)
        else:
            self.stats.age(now_ns - self._force_arrival_ns)
        self._advance(k, force)

    def diagnostic_values(self) -> dict[str, str]:
        return {'sample': str(self.k), **self.auth.diagnostic_values()}


def main(args: list[str] | None = None) -> int:
    return run_node(MasterSimNode, args)


if __name__ == '__main__':
    sys.exit(main())
