"""``link``: carries the master's samples to the slave side across a modelled network link.

It subscribes ``master/joint_states`` and ``master/joint_accelerations`` (the master side's
names) and publishes what comes out of :class:`~teleop_ndob_ros.core.link.LinkModel` on
``link/master/joint_accelerations`` and ``link/master/joint_states`` (the slave side's), in
arrival order, with the master's stamps and values unchanged and tagged anew for the new
names (nodes/auth.py). One packet is one master sample: a state and the acceleration paired
with it (by arrival count, as the ttc pairs them) travel together.

* **Lockstep**: master sample ``k`` is sent at its stamp, and everything that has arrived by
  that stamp is published at once (a packet arriving between samples is read at the next
  one: whole-sample delays), then ``link/delivered`` ``[count so far]`` tagged with sample
  ``k``'s stamp, so the ttc knows when step ``k``'s deliveries are all in
  (:mod:`.master_link`). Deterministic: the loss and jitter come from the seed and the
  sample sequence only, exactly as in ``simulate --master-delay-steps``.
* **Realtime**: a sample is sent at the ROS time it reached the node and published at the
  first tick (``rate_hz``) at or after its arrival time, or at once if already due.

Every link parameter except ``enabled`` and ``seed`` is live (``ros2 param set`` or the
parameter service); packets in flight keep their fate.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import topics
from ..core.link import LinkModel
from ..params import LinkParams, apply_flat
from ..scenario import link_settings
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import (
    Float64ArrayWriter,
    JointStateReader,
    JointStateWriter,
    StampCheck,
    parse_float64_multiarray,
    parse_joint_state,
    vector,
)
from .qos import pub_qos

#: the nodes that publish the master side's topics.
MASTERS = ('master_sim', 'master_replay')
#: accelerations kept for count pairing.
_ACC_KEEP = 64

_Packet = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # stamp, q, qd, eff, qdd


class LinkNode(RigNode):
    """The link (:class:`~teleop_ndob_ros.core.link.LinkModel`) as a node.

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'link'
    params_type = LinkParams

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.model: LinkModel[_Packet] = LinkModel(link_settings(p), p.seed)
        joints = self.common.master_joints
        self.n = len(joints)
        self._reader = JointStateReader(joints, required=('position', 'velocity'))
        self._stamps = StampCheck()
        self._acc: dict[int, np.ndarray] = {}
        self._acc_count = 0
        self._state_count = 0
        self._pending: dict[int, tuple[int, np.ndarray, np.ndarray, np.ndarray]] = {}
        self.published = 0
        self.auth = NodeAuth(self)
        self._state_auth = self.auth.verifier(topics.MASTER_STATE.name)
        self._acc_auth = self.auth.verifier(topics.MASTER_ACCEL.name)
        self._acc_pub = self.create_publisher(Float64MultiArray, topics.LINK_MASTER_ACCEL.name,
                                              pub_qos(topics.LINK_MASTER_ACCEL))
        self._state_pub = self.create_publisher(JointState, topics.LINK_MASTER_STATE.name,
                                                pub_qos(topics.LINK_MASTER_STATE))
        self._marker_pub = (self.create_publisher(
            Float64MultiArray, topics.LINK_DELIVERED.name, pub_qos(topics.LINK_DELIVERED))
            if self.lockstep else None)
        self._acc_out = Float64ArrayWriter(Float64MultiArray, self.n, MultiArrayDimension)
        self._marker_out = Float64ArrayWriter(Float64MultiArray, 1, MultiArrayDimension)
        self._state_out = JointStateWriter(JointState, joints)
        for topic, msg_type, fn in ((topics.MASTER_ACCEL, Float64MultiArray, self._on_accel),
                                    (topics.MASTER_STATE, JointState, self._on_state)):
            self.create_subscription(msg_type, topic.name, self.guarded(topic.name, fn),
                                     self.auth.qos(topic, lockstep=self.lockstep), raw=True)

    # -- the master side -----------------------------------------------------------------
    def _on_accel(self, data: bytes) -> None:
        labels, raw = parse_float64_multiarray(data)
        stamp = self.auth.check_array(self._acc_auth, labels, raw, MASTERS, data)
        count = self._acc_count
        self._acc_count += 1  # counted even if invalid: pairing is by arrival index
        qdd = vector(raw, self.n, 'data')
        self._acc_auth.accept(stamp)
        self._acc[count] = qdd
        if len(self._acc) > _ACC_KEEP:
            del self._acc[min(self._acc)]
        self._try_send(count)

    def _on_state(self, data: bytes) -> None:
        msg = parse_joint_state(data)
        count = self._state_count
        self._state_count += 1
        try:
            self.auth.check_joint_state(self._state_auth, msg, MASTERS, data)
        except Exception:
            self._state_count -= 1  # an outsider's message is not the rig's k-th
            raise
        q, qd, eff = self._reader.read(msg)
        self.check_stamp(self._stamps, msg.stamp_ns)
        self._stamps.accept(msg.stamp_ns)
        self._state_auth.accept(msg.stamp_ns)
        assert q is not None and qd is not None
        self._pending[count] = (msg.stamp_ns, q, qd,
                                eff if eff is not None else np.zeros(self.n))
        if len(self._pending) > _ACC_KEEP:
            del self._pending[min(self._pending)]
        self._try_send(count)

    def _try_send(self, count: int) -> None:
        state = self._pending.get(count)
        qdd = self._acc.get(count)
        if state is None or qdd is None:
            return
        del self._pending[count]
        del self._acc[count]
        stamp, q, qd, eff = state
        if self.lockstep:
            self.model.send(stamp, (stamp, q, qd, eff, qdd))
            self._release(stamp)
            assert self._marker_pub is not None
            msg = self._marker_out.write(np.array([float(self.model.delivered)]))
            self.auth.tag_array(topics.LINK_DELIVERED.name, self._marker_out, stamp)
            self._marker_pub.publish(msg)
            self.step_done()
        else:
            now = self.ros_now_ns()
            self.model.send(now, (stamp, q, qd, eff, qdd))
            self._release(now)

    # -- the slave side ------------------------------------------------------------------
    def _release(self, now_ns: int) -> None:
        for _, (stamp, q, qd, eff, qdd) in self.model.due(now_ns):
            acc = self._acc_out.write(qdd)
            self.auth.tag_array(topics.LINK_MASTER_ACCEL.name, self._acc_out, stamp)
            self._acc_pub.publish(acc)
            state = self._state_out.write(stamp, q, qd, eff)
            self.auth.tag_joint_state(topics.LINK_MASTER_STATE.name, self._state_out, stamp)
            self._state_pub.publish(state)
            self.published += 1

    def on_tick(self, stamp_ns: int, prev_ns: int | None, steady_ns: int) -> None:
        self._release(stamp_ns)

    def check_live_params(self, values: dict[str, Any]) -> None:
        link_settings(apply_flat(self.params, values))  # OutOfRangeError (a CoreError) if bad

    def apply_live_params(self, values: dict[str, Any]) -> None:
        self.model.retune(link_settings(apply_flat(self.params, values)))

    def diagnostic_values(self) -> dict[str, str]:
        m = self.model
        s = m.settings
        out = {'sent': str(m.sent), 'lost': str(m.lost), 'delivered': str(m.delivered),
               'in_flight': str(m.in_flight), 'reordered': str(m.reordered),
               'published': str(self.published),
               'loss_pct_measured': f'{100.0 * m.lost / m.sent:.3f}' if m.sent else 'nan',
               'delay_ms': f'{s.delay_s * 1e3:g}', 'jitter': s.jitter,
               'jitter_ms': f'{s.jitter_s * 1e3:g}', 'loss_model': s.loss_model,
               'loss_pct_expected': f'{100.0 * s.loss_rate:.3f}', 'seed': str(m.seed),
               **self.auth.diagnostic_values()}
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(LinkNode, args)


if __name__ == '__main__':
    sys.exit(main())
