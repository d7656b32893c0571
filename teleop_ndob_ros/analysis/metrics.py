"""Run metrics from a bag alone (``teleop-ndob metrics BAG``); ``docs/analysis.md`` says
how, with the reasons.

:func:`bag_metrics` aligns the bag's signals (:func:`.align.aligned_run`: the slave
interpolated in time onto the master's samples) and returns
:func:`teleop_ndob_ros.scenario.metrics_object` (the keys and values of ``simulate --json``
for the run's own parameters, bounds and ``within_bounds`` included) plus
:data:`BAG_KEYS`: the alignment, the slave's measured rate and jitter, the commands, the
estimate, and one entry per gain set in force (:mod:`.segments`, from the recorded
``/parameter_events``). Without ``slave/disturbance`` (a real slave) the estimation values are
None: unknown, not an error.

The bounds (19) and (36) are computed for the recorded gains (``scenario.bounds_for``, about
0.15 s per gain set), never taken from the bag. :func:`slave_timing_warnings` is what ``run``
warns about after its metrics.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from .. import topics as tp
from ..bag.reader import BagReader
from ..core.grid import period_ns_for
from ..core.metrics import ESTIMATION_KEYS, error_metrics, impedance_fit, signal_summary
from ..scenario import bounds_for, metrics_object
from .align import METRIC_TOPICS, AlignedRun, RunInfo, aligned_run, rig_from_params_yaml, run_info
from .errors import AnalysisError
from .segments import Gains, Segment, in_window

__all__ = ['BAG_KEYS', 'METRIC_TOPICS', 'AlignedRun', 'AnalysisError', 'RunInfo',
           'aligned_run', 'bag_metrics', 'rig_from_params_yaml', 'run_info',
           'slave_timing_warnings']

#: ``run`` warns when the slave's measured rate differs from ``rate_hz`` by more than this
#: share, or its p99 jitter exceeds this share of the rig's period.
RATE_TOLERANCE = 0.02
JITTER_TOLERANCE = 0.1
#: The keys ``metrics BAG`` adds to those of ``simulate --json``.
BAG_KEYS = ('alignment', 'slave_timing', 'commands', 'estimate', 'segments')
#: The per-segment metrics (a subset of the metrics object).
SEGMENT_KEYS = ('samples', 'tracking_rms_rad', 'tracking_max_rad', 'tracking_norm_max_rad',
                'estimation_rms', 'estimation_max', 'estimation_norm_max',
                'bound_tracking_rad', 'bound_estimation', 'within_bounds')


def bag_metrics(bag: BagReader | str | os.PathLike[str], *, t_from_s: float | None = None,
                allow_incomplete: bool = False) -> dict[str, Any]:
    """The metrics object of a recorded run: the keys of ``simulate --json`` and
    :data:`BAG_KEYS`.

    Recorded ``mode`` and ``delay_steps`` are added as in ``simulate``; a ``notes`` list
    is added only when something was assumed (foreign bag, missing samples, interpolation).
    ``segments`` lists the gain sets in force (one unless the gains were changed live),
    each with its own metrics and bounds; the top-level bounds are those of the gains in
    force over the window ``t >= t_from_s`` (with several: the loosest, and
    ``within_bounds`` holds when every segment stays inside its own).

    :param bag: a bag directory / ``.mcap`` file, or an open :class:`BagReader`.
    :param t_from_s: metrics skip samples before this scenario time (s); default: the
        run's ``t_from_s``.
    :param allow_incomplete: analyse a bag whose recorder did not close it (what is
        readable); by default that is an error.
    :raises BagReadError: if the file is missing, foreign or corrupt.
    :raises AnalysisError: if the bag lacks what the metrics need.
    """
    reader = bag if isinstance(bag, BagReader) else BagReader(bag)
    try:
        if reader.incomplete and not allow_incomplete:
            raise AnalysisError(
                f'{reader.path}: incomplete bag ({reader.problems[0]}); repair it with '
                f'`teleop-ndob reindex {reader.path}` or pass --allow-incomplete')
        run = aligned_run(reader)
        if t_from_s is not None and t_from_s > run.t[-1]:
            raise AnalysisError(f'--t-from {t_from_s}: after the last sample '
                                f'({run.t[-1]} s)')
        extra: dict[str, Any] = {}
        rec = run.info.record
        if 'mode' in rec:
            extra['mode'] = rec['mode']
        if 'delay_steps' in rec:
            try:
                extra['delay_steps'] = int(rec['delay_steps'])
            except ValueError:
                extra['delay_steps'] = rec['delay_steps']
        notes = list(run.notes)
        if reader.incomplete:
            notes.extend(f'incomplete bag: {p}' for p in reader.problems)
        try:
            m = _run_metrics(run, t_from_s, extra, notes)
        except ValueError as exc:
            raise AnalysisError(f'{reader.path}: {exc}') from None
        if notes:
            m['notes'] = notes
        from .link import bag_link_metrics  # a run with the network link (docs/network.md)

        link = bag_link_metrics(reader, t_from_s=m['t_from_s'])
        if link is not None:
            m['link'] = link
        from .bilateral_bag import bag_bilateral_metrics, bag_perceived_impedance

        # force feedback (docs/bilateral.md)
        felt = bag_bilateral_metrics(reader, run, t_from_s=m['t_from_s'])
        if felt is not None:
            m['transparency'] = felt
        try:
            m['impedance']['perceived'] = bag_perceived_impedance(
                reader, run, t_from_s=float(m['t_from_s']))
        except ValueError as exc:
            raise AnalysisError(f'{reader.path}: {exc}') from None
        return m
    finally:
        if reader is not bag:
            reader.close()


def _run_metrics(run: AlignedRun, t_from_s: float | None, extra: dict[str, Any],
                 notes: list[str]) -> dict[str, Any]:
    rig = run.info.rig
    t_from = rig.common.t_from_s if t_from_s is None else t_from_s
    cache: dict[Gains, Any] = {}

    def metrics_of(seg: Segment, sl: slice, more: dict[str, Any] | None) -> dict[str, Any]:
        seg_rig = seg.gains.applied_to(rig)
        if seg.gains not in cache:
            cache[seg.gains] = bounds_for(seg_rig)
        d = None if run.d is None else run.d[sl]
        return metrics_object(seg_rig, scenario=run.info.scenario, t=run.t[sl],
                              q_m=run.q_m[sl], q=run.q[sl], d=d, d_hat=run.d_hat[sl],
                              t_from_s=t_from_s, bounds=cache[seg.gains], extra=more)

    window = in_window(run.segments, run.t, t_from) or run.segments[-1:]
    m = metrics_of(window[0], slice(None), extra)
    segments = []
    for seg in run.segments:
        entry: dict[str, Any] = {'t_start_s': float(run.t[seg.start]),
                                 't_end_s': float(run.t[seg.stop - 1]), 'since': seg.since,
                                 **seg.gains.as_dict()}
        if seg in window:
            sm = metrics_of(seg, slice(seg.start, seg.stop), None)
            entry.update({k: sm[k] for k in SEGMENT_KEYS})
        else:
            entry.update(dict.fromkeys(SEGMENT_KEYS))
            entry['samples'] = 0
        segments.append(entry)
    if len(window) > 1:
        inside = [e for e in segments if e['samples']]
        for key in ('bound_estimation', 'bound_tracking_rad'):
            vals = [e[key] for e in inside]
            m[key] = None if any(v is None for v in vals) else max(vals)
        m['within_bounds'] = {k: _all([e['within_bounds'][k] for e in inside])
                              for k in ('estimation', 'tracking')}
        notes.append(f'the gains changed {len(window) - 1} time(s) after t_from: the bounds '
                     'are the loosest of the segments, and within_bounds holds when every '
                     'segment stays inside its own (see segments)')
    if run.d is None:
        notes.append('estimation error unknown: no recorded disturbance (a real slave)')
    m['segments'] = segments
    m['alignment'] = dict(run.alignment)
    m['slave_timing'] = dict(run.slave_timing)
    m['commands'] = _summary(run.tau_t, run.tau, t_from)
    m['estimate'] = _summary(run.t, run.d_hat, t_from)
    m.update(observer_errors(run, float(m['t_from_s'])))
    sent = run.feedback_estimate  # perceived: from the felt torque, bag_metrics
    m['impedance'] = {'perceived': None, 'rendered': None if sent is None or run.qd_m is None
                      else impedance_fit(sent, run.q_m, run.qd_m, t=run.t,
                                         t_from_s=float(m['t_from_s']))}
    return m


def observer_errors(run: AlignedRun, t_from_s: float) -> dict[str, Any]:
    """``estimation_<observer>`` for each observer's own estimate in the bag (the keys and
    values of ``simulate``'s, :func:`~.bilateral.bilateral_metrics`); None values without
    a recorded disturbance."""
    out: dict[str, Any] = {}
    for name, est in run.estimates.items():
        if run.d is None:
            out[f'estimation_{name}'] = dict.fromkeys(ESTIMATION_KEYS)
            continue
        e = error_metrics(run.t, run.q_m, run.q, run.d, est, t_from_s=t_from_s)
        out[f'estimation_{name}'] = {k: e[k] for k in ESTIMATION_KEYS}
    return out


def _all(values: list[bool | None]) -> bool | None:
    if any(v is False for v in values):
        return False
    return None if any(v is None for v in values) else True


def _summary(t: np.ndarray, x: np.ndarray | None, t_from: float) -> dict[str, Any]:
    if x is None:
        return {'samples': 0, 'rms_Nm': None, 'max_Nm': None}
    s = signal_summary(t, x, t_from_s=t_from)
    return {'samples': s['samples'], 'rms_Nm': s['rms'], 'max_Nm': s['max']}


def slave_timing_warnings(m: dict[str, Any]) -> list[str]:
    """What ``run`` warns about after its metrics: the slave's measured rate differs from
    the rig's ``rate_hz`` by more than :data:`RATE_TOLERANCE`, or its p99 stamp jitter
    exceeds :data:`JITTER_TOLERANCE` of the rig's period.

    :param m: a metrics object of :func:`bag_metrics` (others give no warning).
    """
    st = m.get('slave_timing') or {}
    want = m.get('rate_hz')
    out: list[str] = []
    if not want:
        return out
    rate, jitter = st.get('rate_hz'), st.get('jitter_p99_us')
    share = (m.get('alignment') or {}).get('slave_used_share')
    if rate is not None and abs(rate - want) > RATE_TOLERANCE * want:
        used = '' if share is None else f' ({share:.1%} of its samples used)'
        out.append(f'{tp.SLAVE_STATE.name} runs at {rate:.6g} Hz (median interval of its '
                   f"stamps), not the rig's rate_hz = {want:g} Hz; the metrics interpolate it "
                   f"onto the master's samples{used}")
    period_us = period_ns_for(want) / 1e3
    if jitter is not None and jitter > JITTER_TOLERANCE * period_us:
        out.append(f'{tp.SLAVE_STATE.name}: its stamp intervals stray {jitter:.0f} us from '
                   f'their median at p99 (jitter, or lost samples), more than '
                   f"{JITTER_TOLERANCE:.0%} of the rig's period ({period_us:.0f} us)")
    return out
