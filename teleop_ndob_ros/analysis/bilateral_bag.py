"""The ``transparency`` object of a recorded bilateral run (docs/bilateral.md): the force the
operator felt (``human/felt_torque``) against the disturbance the slave met
(``slave/disturbance``), with the gain ``K_f`` of the run record, and the feedback channel's
energy (``master/feedback/*``): the same keys as ``simulate --feedback-gain --json``
(:func:`~teleop_ndob_ros.core.metrics.transparency_metrics`), plus the observed energy's
minimum and the largest damping the passivity controller added; and the impedance the
operator perceives, fitted to that felt torque (``impedance.perceived``, as ``simulate``'s).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import topics
from ..core.metrics import impedance_fit, transparency_metrics
from .align import AlignedRun


def felt_on_master(reader: Any, run: AlignedRun) -> tuple[np.ndarray, np.ndarray] | None:
    """The felt torque on the aligned master samples: ``(keep, rows)``, ``keep`` the
    (N,) mask of the samples that have one, ``rows`` its values there; None for a
    unilateral run (no felt torque recorded).

    Each aligned sample takes the newest felt torque logged at or before it (lockstep: the
    one of the same sample, both logged at its sim time).
    """
    if topics.HUMAN_FELT.name not in {n.lstrip('/') for n in reader.topics}:
        return None
    felt = reader.float64_arrays(topics.HUMAN_FELT.name)
    if len(felt.t_ns) == 0:
        return None
    j = np.searchsorted(felt.t_ns, run.log_ns, side='right') - 1
    keep = j >= 0
    return keep, felt.data[j[keep]]


def bag_perceived_impedance(reader: Any, run: AlignedRun, *, t_from_s: float
                            ) -> dict[str, object] | None:
    """``impedance.perceived``: :func:`~..core.metrics.impedance_fit` of the felt torque
    (:func:`felt_on_master`) against the master's ``q``, ``q̇``, as ``simulate`` fits
    ``τ_felt``; None without a felt torque or the master's velocity."""
    felt = felt_on_master(reader, run)
    if felt is None or run.qd_m is None:
        return None
    keep, rows = felt
    return impedance_fit(rows, run.q_m[keep], run.qd_m[keep], t=run.t[keep],
                         t_from_s=t_from_s)


def bag_bilateral_metrics(reader: Any, run: AlignedRun, *, t_from_s: float
                          ) -> dict[str, Any] | None:
    """``transparency`` of the run, or None for a unilateral run (no felt torque recorded)
    or one whose bag has no disturbance (a real slave: nothing to feel it against)."""
    felt = felt_on_master(reader, run)
    if felt is None or run.d is None:
        return None
    keep, rows = felt
    names = {n.lstrip('/') for n in reader.topics}
    fb = run.info.rig.master_sim.feedback
    out = transparency_metrics(rows, run.d[keep], fb.gain, t=run.t[keep], t_from_s=t_from_s)
    out['tdpa'] = fb.tdpa
    for key, topic, pick in (('energy_dissipated_J', topics.TDPA_DISSIPATED, 'last'),
                             ('energy_W_min_J', topics.TDPA_ENERGY, 'min'),
                             ('damping_max_Nms_per_rad', topics.TDPA_DAMPING, 'max')):
        if topic.name not in names:
            continue
        data = reader.float64_arrays(topic.name).data
        if len(data) == 0:
            continue
        value = (data[-1] if pick == 'last' else data.min(axis=0) if pick == 'min'
                 else data.max(axis=0))
        out[key] = [float(v) for v in value]
    return out
