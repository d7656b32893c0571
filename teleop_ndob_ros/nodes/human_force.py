"""``human_force``: the operator's force ``F_H(t)`` at the master end-effector (eq. 45 by
default), published as ``human/force`` = ``[Fx, Fy]`` (N) for the paper arm; a URDF master takes
as many components as its ``robot.task_axes`` give (docs/robots.md).

Lockstep: one message per ``/clock`` sample k, ``F(t_k)``. Realtime: one per tick, ``F(t)``
with ``t`` the scenario time of the tick (0 at ``rig/start_time``).

Bilateral (``impedance``, docs/bilateral.md): the operator is also an impedance holding the
handle, :class:`~teleop_ndob_ros.core.human.HumanArm` about the path the force alone gives
the master (:func:`~teleop_ndob_ros.core.human.reference_path`, from the master's model and
start under ``master.*``), or with ``intended_path: circle`` about a circle of the hand
(:class:`~teleop_ndob_ros.core.human.CirclePath`, ``circle.*``, the same model's forward
kinematics). On each ``master/joint_states`` sample (stamp ``t_k``) it
publishes ``human/felt_torque`` = ``τ_felt = -τ_h`` (N m, master joint order, tagged with
``t_k``), the impedance's reaction; the master applies ``τ_h`` over the next period. With no
feedback the master stays on the path and ``τ_h`` is exactly zero.
"""

from __future__ import annotations

import sys

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import topics
from ..core.errors import DivergenceError
from ..core.human import HumanArm, intended_path
from ..core.linalg import join
from ..params import HumanForceParams, MasterSimParams
from ..scenario import build_profile, intended_circle, node_model
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import Float64ArrayWriter, JointStateReader, StampCheck
from .parameters import declare_params
from .qos import pub_qos

#: the nodes that publish the master's state.
MASTERS = ('master_sim',)


class HumanForceNode(RigNode):
    """Publishes the human force profile, sampled at ``t_k`` (and, bilateral, the
    operator's felt torque on each master sample).

    :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``cli_args``, ...).
    """

    node_name = 'human_force'
    params_type = HumanForceParams

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.profile = build_profile(self.params.force, role='force')
        self._pub = self.create_publisher(Float64MultiArray, topics.HUMAN_FORCE.name,
                                          pub_qos(topics.HUMAN_FORCE))
        #: components of the force: the profile's (config checks them against the master)
        self.m = int(np.asarray(self.profile.value(0.0)).shape[-1])
        self._out = Float64ArrayWriter(Float64MultiArray, self.m)
        self.published = 0
        self.felt_published = 0
        self.hand: HumanArm | None = None
        if self.params.impedance:
            self._init_impedance()

    def _init_impedance(self) -> None:
        mp = declare_params(self, MasterSimParams, prefix='master.', section='master_sim')
        model = node_model('master_sim', mp, self.common)
        # the intended path over the whole run (a realtime tick past its end holds the last)
        path = intended_path(model, np.array(mp.q0_rad), np.array(mp.qd0_rad_s), self.profile,
                             self.grid, substeps=mp.substeps,
                             circle=intended_circle(self.params))
        self.hand = HumanArm(model, self.params.hand, path)
        n = model.n
        self.auth = NodeAuth(self)
        self._master_auth = self.auth.verifier(topics.MASTER_STATE.name)
        self._master_reader = JointStateReader(self.common.master_joints,
                                               required=('position', 'velocity'))
        self._master_stamps = StampCheck()
        self._felt_pub = self.create_publisher(Float64MultiArray, topics.HUMAN_FELT.name,
                                               pub_qos(topics.HUMAN_FELT))
        self._felt_out = Float64ArrayWriter(Float64MultiArray, n, MultiArrayDimension)
        self.create_subscription(JointState, topics.MASTER_STATE.name,
                                 self.guarded(topics.MASTER_STATE.name, self._on_master_state),
                                 self.auth.qos(topics.MASTER_STATE, lockstep=self.lockstep),
                                 raw=True)

    def _publish(self, t: float) -> None:
        f = np.asarray(self.profile.value(t), dtype=float)
        if f.shape != (self.m,) or not np.isfinite(f).all():
            raise DivergenceError(f'human force profile gave {f.tolist()} at t = '
                                  f'{t} s: expected {self.m} finite values (N)')
        self._out.write(f)
        self._pub.publish(self._out.serialized())
        self.published += 1

    def _on_master_state(self, data: bytes) -> None:
        stamp, q, qd, _ = self.take_joint_state(data, self._master_reader, self._master_stamps,
                                                self._master_auth, MASTERS)
        assert q is not None and qd is not None and self.hand is not None
        # the sample's index on the grid (realtime: the nearest, held past the run's end)
        k = (self.k_of(stamp) if self.lockstep
             else min(max(0, round(self.t_of_stamp(stamp) / self.h_s)), self.grid.steps))
        tau_h, _ = self.hand.torque_c(k, tuple(q.tolist()), tuple(qd.tolist()))
        msg = self._felt_out.write(-join(tau_h))
        self.auth.tag_array(topics.HUMAN_FELT.name, self._felt_out, stamp)
        self._felt_pub.publish(msg)
        self.felt_published += 1

    def on_clock_step(self, k: int) -> None:
        self._publish(self.t_of(k))
        self.step_done()

    def on_tick(self, stamp_ns: int, prev_ns: int | None, steady_ns: int) -> None:
        self._publish(max(0.0, self.t_at(stamp_ns)))

    def diagnostic_values(self) -> dict[str, str]:
        out = {'published': str(self.published)}
        if self.hand is not None:
            out['felt_published'] = str(self.felt_published)
            out.update(self.auth.diagnostic_values())
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(HumanForceNode, args)


if __name__ == '__main__':
    sys.exit(main())
