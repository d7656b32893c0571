"""Run metrics from a bag alone (``teleop-ndob metrics BAG``).

:func:`bag_metrics` reads ``master/joint_states``, ``slave/joint_states``,
``slave/disturbance`` and ``ndob/disturbance_estimate`` as columns (no per-message
deserialization), aligns them by header stamp, and returns
:func:`teleop_ndob_ros.scenario.metrics_object`: the same keys and values as
``simulate --json`` for the run's own parameters, bounds and ``within_bounds`` included.

Alignment: the sample index of a message is ``k = (stamp - start_ns) / period_ns`` with
``start_ns = start_time_s`` (a realtime run: the recorded ``rig/start_time``) and the period
of the recorded ``rate_hz``; samples present on all four topics are used, at scenario time
``t_k = k period`` (the times the offline simulator uses, bit for bit). Joints are matched
by name: ``rig.common.joints`` for the slave side, ``master_joints`` for the master,
whatever order a message lists them in.

Parameters come from the bag's run record (``params_yaml``, written by
:mod:`.record` and by the graph runner). The bounds (19) and (36) are computed for the recorded
parameters (``scenario.bounds_for``, about 0.15 s), never taken from the bag.
A bag without a run record (written by another tool) is analysed with the package defaults,
its rate and duration inferred from the slave stamps and sample 0 at its first slave stamp
(any clock, a robot's wall clock too); the result's ``notes`` say so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import topics as tp
from ..bag.errors import BagReadError
from ..bag.reader import BagReader, JointStateSeries
from ..config import ConfigError, load_config_text, load_rig, resolve
from ..core.plant import period_ns_for, sample_time_s
from ..params import RigParams
from ..scenario import metrics_object
from .record import PARAMS_YAML_KEY, start_ns

#: The topics the metrics need.
METRIC_TOPICS = (tp.MASTER_STATE, tp.SLAVE_STATE, tp.DISTURBANCE, tp.DISTURBANCE_ESTIMATE)


class AnalysisError(ValueError):
    """A bag cannot be analysed; the message names the bag, the topic and what was expected."""


@dataclass
class RunInfo:
    """A bag's run: its parameters and where they came from.

    :param rig: the resolved parameters (recorded, or defaults for a foreign bag).
    :param scenario: recorded scenario name, ``'unknown'`` for a foreign bag.
    :param record: the raw run record (``{}`` if none).
    :param notes: what was assumed.
    """

    rig: RigParams
    scenario: str
    record: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def foreign(self) -> bool:
        return PARAMS_YAML_KEY not in self.record


@dataclass
class AlignedRun:
    """The metric signals on a common sample grid, rows = samples, columns = joints.

    :param k: (N,) sample indices; :param t: (N,) scenario times ``k period``, s.
    :param q_m, q: master and slave angles, rad; :param d, d_hat: disturbance and estimate,
        N m (NaN where the bag lacks them).
    """

    info: RunInfo
    k: np.ndarray
    t: np.ndarray
    q_m: np.ndarray
    q: np.ndarray
    d: np.ndarray | None  # None when the bag has no slave/disturbance (a real slave)
    d_hat: np.ndarray
    notes: list[str] = field(default_factory=list)


def rig_from_params_yaml(text: str, *, source: str) -> RigParams:
    """Resolve a recorded ROS 2 params file (``/**`` and one section per node) with the
    config loader's own checks.

    :raises AnalysisError: if it is not valid YAML or the values do not validate.
    """
    try:
        return resolve(load_config_text(text, source=source))
    except ConfigError as exc:
        raise AnalysisError(f'recorded parameters do not validate: {exc}') from None


def run_info(reader: BagReader) -> RunInfo:
    """The run's parameters from the bag's run record, or defaults for a foreign bag."""
    record = reader.run_record() or {}
    source = f'{reader.path} (run record)'
    if PARAMS_YAML_KEY in record:
        rig = rig_from_params_yaml(record[PARAMS_YAML_KEY], source=source)
        return RunInfo(rig=rig, scenario=record.get('scenario', 'unknown'), record=record)
    note = ('no run record with params_yaml (a bag not written by teleop_ndob_ros): '
            'the package defaults (paper scenario) are assumed')
    return RunInfo(rig=load_rig(), scenario='unknown', record=record, notes=[note])


def _columns(series: JointStateSeries, field_name: str, want: tuple[str, ...], *,
             topic: str, path: Path, by_order_ok: bool, notes: list[str]) -> np.ndarray:
    """The ``field_name`` columns of ``series`` in the order of ``want`` (matched by name)."""
    arr: np.ndarray = getattr(series, field_name)
    names = tuple(series.names)
    if arr.shape[0] and arr.shape[1] != len(names):
        raise AnalysisError(f'{path}: topic {topic}: {field_name} has {arr.shape[1]} values '
                            f'but {len(names)} joint names; expected one {field_name} per '
                            f'joint {list(want)}')
    missing = [j for j in want if j not in names]
    if not missing:
        idx = [names.index(j) for j in want]
        return arr[:, idx]
    if by_order_ok and len(names) == len(want):
        notes.append(f'{topic}: joints {list(names)} are not {list(want)}; taken in '
                     'message order')
        return arr
    raise AnalysisError(f'{path}: topic {topic}: joints {list(names)} lack {missing}; '
                        f"expected {list(want)} (the run's joints parameters)")


def _sample_index(stamp: np.ndarray, start: int, period: int, *, topic: str,
                  notes: list[str]) -> np.ndarray:
    off = stamp - start
    k = np.floor_divide(off + period // 2, period)
    resid = off - k * period
    if np.any(resid != 0):
        notes.append(f'{topic}: stamps off the sample grid by up to '
                     f'{np.max(np.abs(resid)) / 1e6:.3f} ms; aligned to the nearest sample')
    return k


def recorded_start_ns(reader: BagReader, rig: RigParams) -> int:
    """Sample 0's stamp (ns): ``start_time_s`` in lockstep; in realtime the ROS time the
    run recorded on ``rig/start_time`` (stamps are the nodes' ROS clocks)."""
    if rig.common.timing == 'realtime' and ('/' + tp.RIG_START.name) in reader.topics:
        for m in reader.messages(['/' + tp.RIG_START.name]):
            t = reader.deserialize(m)
            return int(t.sec) * 1_000_000_000 + int(t.nanosec)
    return start_ns(rig)


def aligned_run(reader: BagReader, info: RunInfo | None = None) -> AlignedRun:
    """Read the metric topics and align them by header stamp (see the module docstring).

    :raises AnalysisError: if a topic is missing, empty, or lacks the run's joints.
    """
    info = info if info is not None else run_info(reader)
    path = reader.path
    notes = list(info.notes)
    series: dict[str, JointStateSeries] = {}
    for topic in METRIC_TOPICS:
        try:
            series[topic.name] = reader.joint_states(topic.name)
        except BagReadError as exc:
            if 'no topic' in str(exc) and topic is tp.DISTURBANCE:
                # A real slave: the disturbance is unknown, so is the estimation error.
                notes.append(f'no topic {topic.name} (a real slave?): estimation metrics '
                             'are unknown')
                continue
            if 'no topic' in str(exc):
                need = ', '.join(t.name for t in METRIC_TOPICS)
                raise AnalysisError(f'{path}: no topic {topic.name}; metrics need {need}'
                                    ) from None
            raise
        if len(series[topic.name].stamp_ns) == 0:
            raise AnalysisError(f'{path}: topic {topic.name} has no messages')
    rig = info.rig
    start = recorded_start_ns(reader, rig)
    if info.foreign:
        rig, start, more = _infer_timing(rig, series[tp.SLAVE_STATE.name])
        info.rig = rig
        notes.extend(more)
    c = rig.common
    period = period_ns_for(c.rate_hz)
    slave_j, master_j = tuple(c.joints), tuple(c.master_joints)
    have_d = tp.DISTURBANCE.name in series
    cols = {
        'q_m': _columns(series[tp.MASTER_STATE.name], 'position', master_j,
                        topic=tp.MASTER_STATE.name, path=path, by_order_ok=info.foreign,
                        notes=notes),
        'q': _columns(series[tp.SLAVE_STATE.name], 'position', slave_j,
                      topic=tp.SLAVE_STATE.name, path=path, by_order_ok=info.foreign,
                      notes=notes),
        'd_hat': _columns(series[tp.DISTURBANCE_ESTIMATE.name], 'effort', slave_j,
                          topic=tp.DISTURBANCE_ESTIMATE.name, path=path,
                          by_order_ok=info.foreign, notes=notes),
    }
    if have_d:
        cols['d'] = _columns(series[tp.DISTURBANCE.name], 'effort', slave_j,
                             topic=tp.DISTURBANCE.name, path=path, by_order_ok=info.foreign,
                             notes=notes)
    topic_of = {'q_m': tp.MASTER_STATE.name, 'q': tp.SLAVE_STATE.name,
                'd_hat': tp.DISTURBANCE_ESTIMATE.name}
    if have_d:
        topic_of['d'] = tp.DISTURBANCE.name
    idx: dict[str, np.ndarray] = {}
    for key, name in topic_of.items():
        k = _sample_index(series[name].stamp_ns, start, period, topic=name, notes=notes)
        if cols[key].shape[1] == 0:
            raise AnalysisError(f'{path}: topic {name} has no '
                                f'{"position" if key in ("q", "q_m") else "effort"} values')
        idx[key] = k
    common = idx['q']
    for key in idx:
        common = np.intersect1d(common, idx[key])
    common = common[common >= 0]
    if len(common) == 0:
        raise AnalysisError(f'{path}: the four metric topics share no sample stamp '
                            f'(start {start} ns, period {period} ns)')
    out: dict[str, np.ndarray] = {}
    for key, k in idx.items():
        uniq, first = np.unique(k, return_index=True)
        if len(uniq) != len(k):
            notes.append(f'{topic_of[key]}: {len(k) - len(uniq)} repeated sample stamps; '
                         'the first of each kept')
        pos = first[np.searchsorted(uniq, common)]
        out[key] = cols[key][pos]
        dropped = len(uniq) - len(common)
        if dropped > 0 and key == 'q':
            notes.append(f'{dropped} slave samples have no matching sample on another topic')
    expected = int(round(c.duration_s * 1e9 / period)) + 1
    if len(common) < expected and not info.foreign:
        notes.append(f'{len(common)} aligned samples of the {expected} the run should have '
                     f'(last at t = {sample_time_s(int(common[-1]), period)} s)')
    # (k period_ns) / 1e9 as sample_time_s computes it: exact int64 product, one division.
    t = (common.astype(np.int64) * period) / 1e9
    return AlignedRun(info=info, k=common, t=t, q_m=out['q_m'], q=out['q'], d=out.get('d'),
                      d_hat=out['d_hat'], notes=notes)


def _infer_timing(rig: RigParams, slave: JointStateSeries
                  ) -> tuple[RigParams, int, list[str]]:
    """Rate and duration of a foreign bag from its slave stamps, and its first stamp (ns;
    any clock, e.g. the wall clock of a real robot, so it is not put into the parameters)."""
    stamps = np.unique(slave.stamp_ns)
    notes = []
    over: dict[str, Any] = {}
    if len(stamps) > 1:
        period = int(np.median(np.diff(stamps)))
        rate = 1e9 / period
        over['rate_hz'] = rate
        over['duration_s'] = max(float(stamps[-1] - stamps[0]) / 1e9, 1e-3)
        if rig.common.t_from_s >= over['duration_s']:
            over['t_from_s'] = 0.0
        notes.append(f'rate {rate:g} Hz and duration {over["duration_s"]:g} s inferred from '
                     f'the slave stamps; sample 0 is the first slave stamp')
    try:
        rig = load_rig(overrides={'common': over})
    except ConfigError as exc:
        raise AnalysisError(f'cannot infer the timing of a foreign bag: {exc}') from None
    return rig, int(stamps[0]), notes


def bag_metrics(bag: BagReader | str | os.PathLike[str], *, t_from_s: float | None = None,
                allow_incomplete: bool = False) -> dict[str, Any]:
    """The metrics object of a recorded run (the keys of ``simulate --json``).

    Recorded ``mode`` and ``delay_steps`` are added as in ``simulate``; a ``notes`` list
    is added only when something was assumed (foreign bag, missing samples).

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
        rig = run.info.rig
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
        if notes:
            extra['notes'] = notes
        try:
            return metrics_object(rig, scenario=run.info.scenario, t=run.t, q_m=run.q_m,
                                  q=run.q, d=run.d, d_hat=run.d_hat, t_from_s=t_from_s,
                                  extra=extra)
        except ValueError as exc:
            raise AnalysisError(f'{reader.path}: {exc}') from None
    finally:
        if reader is not bag:
            reader.close()
