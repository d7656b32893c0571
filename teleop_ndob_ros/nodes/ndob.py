"""``ndob``: the nonlinear disturbance observer (10)-(15) on the *nominal* slave model.

It subscribes to ``slave/joint_states`` only (never to ``slave/disturbance``): the observer
works from positions, velocities and the ``effort`` field, the torque the driver actually
applied over the last period, exactly what a real ros2_control driver reports.

Lockstep: on each slave sample k, k = 0 -> ``reset(q, q̇)``, else ``update(q, q̇, effort, h)``
with ``h`` from the stamp difference; ``ndob/disturbance_estimate`` (effort = ``d̂``, stamp =
the slave stamp) follows at once. Realtime: the same on every sample as it arrives, whatever
the driver's rate, phase or jitter: ``h`` is the true stamp difference (each new ``h``
discretised exactly from the eigen-decomposition of L, no ``expm``: ``variable_h``).
Samples further apart than ``gap_timeout_s`` restart the observer from the
current state with ``reset(q, q̇, d̂_last)``, so the estimate does not jump. ``L`` is live:
an invalid value is rejected with the core's message; a valid one re-bases δ (no jump in d̂).
An estimate that is non-finite or has a norm above ``max_estimate_Nm`` is fatal.

``observer`` (``ndob | momentum | both``) chooses what runs on the samples, through the
core's :class:`~teleop_ndob_ros.core.momentum.ObserverSet`: the NDOB, the generalized
momentum observer (gain ``momentum_gain``) or both. ``ndob/disturbance_estimate`` carries the
one the TTC cancels (``estimate_used``), ``ndob/feedback_estimate`` the one the master feels
(``feedback_estimate``) on every sample, and with ``both`` ``ndob/estimates/<observer>``
each one's own (docs/bilateral.md).
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from sensor_msgs.msg import JointState

from .. import topics
from ..core.errors import CoreError, DivergenceError
from ..core.momentum import MomentumObserver, ObserverSet, resolve_estimates
from ..core.ndob import NonlinearDisturbanceObserver, validate_observer_gain
from ..params import NdobParams, ParamError
from ..scenario import matrix, node_model
from .auth import NodeAuth
from .base import RigNode, run_node
from .convert import JointStateReader, JointStateWriter, StampCheck, sum_sq
from .qos import pub_qos

#: the rig's node that publishes the slave state (an external driver's is exempt).
SLAVES = ('slave_sim',)


class NdobNode(RigNode):
    """Publishes ``d̂`` from the slave's joint states.

    :param kwargs: passed to ``rclpy.node.Node``.
    """

    node_name = 'ndob'
    params_type = NdobParams
    uses_timer = False  # realtime: event-driven, one update per slave sample

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        p = self.params
        model = node_model(self.node_name, p, self.common)
        try:
            # the gain must suit the sample rate (16.8)
            validate_observer_gain(matrix(p.L), model.n, self.h_s)
            used, felt = resolve_estimates(p.observer, p.estimate_used, p.feedback_estimate)
            ndob = (None if p.observer == 'momentum' else
                    NonlinearDisturbanceObserver(model, matrix(p.L),
                                                 variable_h=not self.lockstep))
            momentum = (None if p.observer == 'ndob'
                        else MomentumObserver(model, p.momentum_gain))
        except CoreError as exc:
            raise ParamError(f'{self.get_name()}: L = {list(p.L)}, observer = '
                             f'{p.observer!r}, estimate_used = {p.estimate_used!r}, '
                             f'feedback_estimate = {p.feedback_estimate!r}, momentum_gain = '
                             f'{p.momentum_gain}: {exc}') from None
        self.observer = ObserverSet(ndob, momentum, used, felt=felt, keep_history=False)
        self._ndob = ndob
        self.gap_ns = int(round(p.gap_timeout_s * 1e9))
        self._max_sq = p.max_estimate_Nm ** 2
        self.d_hat: np.ndarray | None = None
        self.last_stamp_ns: int | None = None  # the sample the estimate belongs to
        self._q: np.ndarray | None = None
        self._qd: np.ndarray | None = None
        self.resets = 0
        self._reader = JointStateReader(self.common.joints)
        self._stamps = StampCheck()
        # (topic, publisher, writer, which estimate): the TTC's last, as it closes the step
        outs = [(topics.FEEDBACK_ESTIMATE, felt)]
        if p.observer == 'both':
            outs += [(topics.OBSERVER_ESTIMATES[k], k) for k in self.observer.members]
        outs.append((topics.DISTURBANCE_ESTIMATE, used))
        self._outs = [(t.name, self.create_publisher(JointState, t.name, pub_qos(t)),
                       JointStateWriter(JointState, self.common.joints, fields=('effort',)),
                       k) for t, k in outs]
        # tags the estimate for the ttc, takes slave states only from the rig (nodes/auth.py)
        self.auth = NodeAuth(self)
        self._slave_auth = self.auth.verifier(topics.SLAVE_STATE.name)
        self.create_subscription(JointState, topics.SLAVE_STATE.name,
                                 self.guarded(topics.SLAVE_STATE.name, self._on_slave_state),
                                 self.auth.qos(topics.SLAVE_STATE, lockstep=self.lockstep),
                                 raw=True)

    def _on_slave_state(self, data: bytes) -> None:
        stamp, q, qd, effort = self.take_joint_state(data, self._reader, self._stamps,
                                                     self._slave_auth, SLAVES)
        assert q is not None and qd is not None and effort is not None
        self._process(stamp, q, qd, effort)
        if self.lockstep:
            self.step_done()
        else:  # event-driven: the stream's intervals, the sample's age by this node's clock
            self.stats.tick(time.monotonic_ns())
            self.stats.age(max(0, self.ros_now_ns() - stamp))

    def _process(self, stamp: int, q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> None:
        obs = self.observer
        # the component form straight (core/linalg.py), as the array API converts
        qc, qdc = tuple(q.tolist()), tuple(qd.tolist())
        if not obs.initialized or self.last_stamp_ns is None:
            d_hat = obs.reset_c(qc, qdc)
        elif stamp - self.last_stamp_ns > self.gap_ns:
            gap = (stamp - self.last_stamp_ns) / 1e9
            d_hat = obs.reset_c(qc, qdc, True)  # every observer from its own last estimate
            self.resets += 1
            self.warn_throttled(('observer', 'gap'),
                                f'{gap:.6f} s since the previous slave sample (> gap_timeout_s '
                                f'= {self.params.gap_timeout_s} s): observer restarted from '
                                f'the current state, estimate kept')
        else:
            d_hat = obs.update_c(qc, qdc, tuple(effort.tolist()),
                                 (stamp - self.last_stamp_ns) / 1e9)
        estimates = obs.last
        for name, est in estimates.items():
            sq = sum_sq(est)  # NaN and inf propagate: one test covers both
            if not sq <= self._max_sq:
                raise DivergenceError(
                    f'disturbance estimate ({name}) {list(est)} N m at t = '
                    f'{self.t_of_stamp(stamp):.6f} s is non-finite or beyond '
                    f'max_estimate_Nm = {self.params.max_estimate_Nm}')
        self.d_hat = np.array(d_hat, dtype=float)
        self.last_stamp_ns = stamp
        self._q, self._qd = q, qd
        for topic, pub, out, which in self._outs:
            out.write(stamp, effort=estimates[which])
            self.auth.tag_joint_state(topic, out, stamp)
            pub.publish(out.serialized())

    def check_live_params(self, values: dict[str, Any]) -> None:
        if 'L' in values:
            validate_observer_gain(values['L'], len(self.common.joints), self.h_s)

    def apply_live_params(self, values: dict[str, Any]) -> None:
        # L is the NDOB's: with observer 'momentum' it is kept for a later start only
        if 'L' in values and self._ndob is not None:
            self._ndob.set_gain(values['L'], self._q, self._qd, h_s=self.h_s)

    def diagnostic_values(self) -> dict[str, str]:
        out = {'observer_restarts': str(self.resets), **self.auth.diagnostic_values()}
        if self.d_hat is not None:
            out['d_hat_Nm'] = str([round(float(x), 6) for x in self.d_hat])
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(NdobNode, args)


if __name__ == '__main__':
    sys.exit(main())
