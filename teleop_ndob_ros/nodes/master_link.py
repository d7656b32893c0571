"""The ttc's master input across the link: ``link/master/*`` into a
:class:`~teleop_ndob_ros.core.prediction.MasterReceiver` (``ttc.link.enabled``).

The ttc keeps its own code for the direct master; with a link it asks this object instead:

* the samples arrive on ``link/master/joint_accelerations`` and ``link/master/joint_states``
  (the state and its acceleration paired by arrival count, the link publishing the
  acceleration first); a sample not newer than the newest (the link reordered it) is
  counted (``link.out_of_order``) and never used: the reference never goes back in time.
  With the run's key such a sample is recognised by its valid tag before the verifier's
  replay check, which would otherwise reject it as a replay;
* **lockstep**: step ``k`` is ready when ``link/delivered`` for step ``k``'s stamp is in and
  as many samples have been received as it says were delivered (messages on two topics
  may arrive in either order; the count makes the step deterministic);
* the reference for the slave sample at stamp ``t`` is the receiver's at ``t``
  (prediction, or the hold after ``ttc.link.master_timeout_s``); the one-way delay is
  ``t - stamp`` of the newest sample, both stamps on one clock (docs/network.md).
"""

from __future__ import annotations

import hmac
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..core.prediction import MasterReceiver
from .auth import TAG_PREFIX, label_stamp
from .convert import JointStateReader, parse_float64_multiarray, parse_joint_state, vector

LINKS = ('link',)
_KEEP = 64


class LinkedMasterInput:
    """Subscribes the link's slave-side topics on ``node`` (a ttc) and serves references.

    :param node: the :class:`~.ttc.TtcNode` (a RigNode with ``auth``, ``params.link``).
    """

    def __init__(self, node: Any) -> None:
        self.node = node
        lp = node.params.link
        self.n = n = len(node.common.master_joints)
        self.receiver = MasterReceiver(n, lp.master_prediction, lp.master_timeout_s,
                                       lp.master_blend_s)
        self._reader = JointStateReader(node.common.master_joints,
                                        required=('position', 'velocity'))
        auth = node.auth
        self._state_auth = auth.verifier(topics.LINK_MASTER_STATE.name)
        self._acc_auth = auth.verifier(topics.LINK_MASTER_ACCEL.name)
        self._marker_auth = auth.verifier(topics.LINK_DELIVERED.name)
        self._acc: dict[int, np.ndarray | None] = {}
        self._states: dict[int, tuple[int, np.ndarray, np.ndarray] | None] = {}
        self._tag_of = ''
        self._acc_count = 0
        self._state_count = 0
        self.complete = 0  # samples with both parts in
        self.marker: tuple[int, int] | None = None  # lockstep: (stamp, delivered count)
        self.delay_ns: list[int] = []  # one-way delays of the samples used (ring)
        self.delay_max_ns = 0
        subs = [(topics.LINK_MASTER_ACCEL, Float64MultiArray, self._on_accel),
                (topics.LINK_MASTER_STATE, JointState, self._on_state)]
        if node.lockstep:
            subs.append((topics.LINK_DELIVERED, Float64MultiArray, self._on_marker))
        for topic, msg_type, fn in subs:
            node.create_subscription(msg_type, topic.name, node.guarded(topic.name, fn),
                                     auth.qos(topic, lockstep=node.lockstep), raw=True)

    def _mode(self, values: dict[str, Any]) -> tuple[str, float, float]:
        r = self.receiver
        return (values.get('link.master_prediction', r.prediction),
                float(values.get('link.master_timeout_s', r.timeout_ns / 1e9)),
                float(values.get('link.master_blend_s', r.blend_ns / 1e9)))

    def check_mode(self, values: dict[str, Any]) -> None:
        """Validate live ``link.master_*`` values (raises OutOfRangeError); changes nothing."""
        MasterReceiver(self.n, *self._mode(values))

    def set_mode(self, values: dict[str, Any]) -> None:
        """Apply live ``link.master_prediction`` / ``_timeout_s`` / ``_blend_s``."""
        self.receiver.set_mode(*self._mode(values))

    # -- inputs --------------------------------------------------------------------------
    def _late(self, topic: str, stamp: int, names: Any, *arrays: Any) -> bool:
        """A tagged sample older than the newest accepted one on ``topic``: the link
        reordered it. True (counted, never used) if its tag is valid; False if it is not one
        (then the verifier judges it, and rejects a replay)."""
        v = self._acc_auth if topic == topics.LINK_MASTER_ACCEL.name else self._state_auth
        signer = self.node.auth.signer
        if signer is None or v.last_ns is None or stamp > v.last_ns:
            return False
        return hmac.compare_digest(signer.tag(topic, stamp, names, *arrays), self._tag_of)

    def _on_accel(self, data: bytes) -> None:
        labels, raw = parse_float64_multiarray(data)
        stamp = label_stamp(labels[0]) if labels else None
        self._tag_of = labels[0].rsplit(':', 1)[-1] if stamp is not None else ''
        count = self._acc_count
        if stamp is not None and self._late(topics.LINK_MASTER_ACCEL.name, stamp, (), raw):
            self._acc_count += 1
            self._acc[count] = None  # reordered: paired, counted, not used
            self._pair(count)
            return
        stamp = self.node.auth.check_array(self._acc_auth, labels, raw, LINKS, data)
        self._acc_count += 1
        self._acc[count] = vector(raw, self.n, 'data')
        self._acc_auth.accept(stamp)
        self._pair(count)

    def _on_state(self, data: bytes) -> None:
        msg = parse_joint_state(data)
        count = self._state_count
        fid = msg.frame_id
        self._tag_of = fid[len(TAG_PREFIX):] if fid.startswith(TAG_PREFIX) else ''
        if self._tag_of and self._late(topics.LINK_MASTER_STATE.name, msg.stamp_ns, msg.name,
                                       msg.position, msg.velocity, msg.effort):
            self._state_count += 1
            self._states[count] = None
            self._pair(count)
            return
        self.node.auth.check_joint_state(self._state_auth, msg, LINKS, data)
        q, qd, _ = self._reader.read(msg)
        assert q is not None and qd is not None
        self._state_count += 1
        self._state_auth.accept(msg.stamp_ns)
        self._states[count] = (msg.stamp_ns, q, qd)
        self._pair(count)

    def _pair(self, count: int) -> None:
        if count not in self._states or count not in self._acc:
            for d in (self._states, self._acc):
                if len(d) > _KEEP:
                    del d[min(d)]
            return
        s, a = self._states.pop(count), self._acc.pop(count)
        self.complete += 1
        if s is None or a is None:  # reordered by the link: older than the newest
            self.receiver.out_of_order += 1
        else:
            self.receiver.receive(s[0], s[1], s[2], a)
        if self.node.lockstep:
            self.node.try_linked_step()

    def _on_marker(self, data: bytes) -> None:
        labels, raw = parse_float64_multiarray(data)
        stamp = self.node.auth.check_array(self._marker_auth, labels, raw, LINKS, data)
        count = vector(raw, 1, 'data')[0]
        self._marker_auth.accept(stamp)
        if stamp is None:  # no key: the step is the newest /clock's
            stamp = self.node.sim_now_ns
        self.marker = (stamp, int(count))
        self.node.try_linked_step()

    # -- for the ttc ---------------------------------------------------------------------
    def ready(self, stamp_ns: int) -> bool:
        """Lockstep: every delivery of the step at ``stamp_ns`` is in."""
        m = self.marker
        return m is not None and m[0] == stamp_ns and self.complete >= m[1]

    def reference(self, now_ns: int, q_slave: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_m, q̇_m, q̈_m)`` for (20) at ``now_ns`` (the slave sample's stamp)."""
        r = self.receiver
        r.hold_at(q_slave)
        ref = r.reference(now_ns)
        age = r.last_age_ns
        if age is not None:
            if len(self.delay_ns) >= 4096:
                self.delay_ns.pop(0)
            self.delay_ns.append(age)
            self.delay_max_ns = max(self.delay_max_ns, age)
        return ref

    def stale_ok(self) -> bool:
        """The hold covers a silent master: the ttc's own master staleness check is off."""
        return True

    def diagnostic_values(self) -> dict[str, str]:
        r = self.receiver
        out = {'link.master_prediction': r.prediction, 'link.holding': str(r.holding).lower(),
               'link.holds': str(r.holds), 'link.received': str(r.received),
               'link.out_of_order': str(r.out_of_order)}
        if self.delay_ns:
            d = np.asarray(self.delay_ns) / 1e6
            out['link.delay_ms_p50'] = f'{np.percentile(d, 50):.3f}'
            out['link.delay_ms_p99'] = f'{np.percentile(d, 99):.3f}'
            out['link.delay_ms_max'] = f'{self.delay_max_ns / 1e6:.3f}'
        if r.holding:
            out['link.hold_because'] = (
                'no master sample yet' if r.stamp_ns is None else
                f'newest master sample is {(r.last_age_ns or 0) / 1e9:.3f} s old '
                f'(> master_timeout_s = {r.timeout_ns / 1e9:g} s)')
        return out
