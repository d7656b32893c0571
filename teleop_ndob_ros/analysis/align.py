"""A recorded run's signals on one timeline (:func:`aligned_run`), for the metrics and the
figures; ``docs/analysis.md`` says how and why.

The master's samples (their header stamps) are the timeline: the reference the slave must
track. The slave's ``q``, the estimate and the disturbance are interpolated linearly in time
at each master stamp (:func:`~teleop_ndob_ros.core.metrics.interpolate_linear`), only inside
each stream's span and across intervals up to :data:`GAP_FACTOR` times its median interval;
at a stamp they share, the value is copied. A lockstep bag has one stamp grid, so every value
is copied and the metrics are those of the offline simulator bit for bit; a 500 Hz driver
against a 1 kHz rig, with its own phase and jitter, is interpolated and all its samples are
used. Scenario time is ``t = (stamp - start_ns) / 1e9`` with ``start_ns = start_time_s``
(``k period`` for a run on the grid), or from the first master stamp when the stamps are on
another clock (the ROS time of a real robot). Joints are matched by name:
``rig.common.joints`` for the slave side, ``master_joints`` for the master, whatever order a
message lists them in.

Without ``slave/disturbance`` (absent, or recorded without a message: a real slave) the
disturbance is None and the estimation error unknown; the rest is aligned as usual.

Parameters come from the bag's run record (``params_yaml``, written by :mod:`.record` and
by the graph runner). A bag without a run record (written by another tool) is analysed with
the package defaults, its rate and duration inferred from the slave stamps and sample 0 at
its first slave stamp (any clock, a robot's wall clock too); ``notes`` say so.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import topics as tp
from ..bag.errors import BagReadError
from ..bag.reader import BagReader, JointStateSeries
from ..config import ConfigError, load_config_text, load_rig, resolve, sample_grid
from ..core.metrics import interpolate_linear, stamp_timing
from ..params import RigParams
from .errors import AnalysisError
from .record import PARAMS_YAML_KEY
from .segments import Gains, Segment, gain_changes, split_segments

#: The topics the metrics read (``slave/disturbance`` only where the slave is simulated).
METRIC_TOPICS = (tp.MASTER_STATE, tp.SLAVE_STATE, tp.DISTURBANCE, tp.DISTURBANCE_ESTIMATE)
#: Each observer's own estimate (``ndob.observer: both``), aligned when the bag has it.
ESTIMATE_TOPICS = {'ndob': tp.ESTIMATE_NDOB, 'momentum': tp.ESTIMATE_MOMENTUM}
#: ... and the one the master is sent (every bag of the ``ndob`` node since it has it).
_OPTIONAL_TOPICS = {**ESTIMATE_TOPICS, 'feedback': tp.FEEDBACK_ESTIMATE}
#: A slave (estimate, disturbance) interval longer than this many of its median intervals
#: is a gap: master samples inside it are not aligned.
GAP_FACTOR = 3.0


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

    The rows are the master's samples (its header stamps) that the other topics span.

    :param k: (N,) nearest sample indices; :param t: (N,) scenario times, s (``k period``
        exactly for a run on the sample grid).
    :param q_m, q: master and slave angles, rad; :param d, d_hat: disturbance and estimate,
        N m (``d`` None when the bag has none: a real slave).
    :param log_ns: (N,) the recorder's receive times of the master samples, ns.
    :param segments: the gain sets in force (:mod:`.segments`), at least one.
    :param alignment: how the slave was aligned (``aligned``, ``slave_used_share``, ...).
    :param slave_timing: the slave's rate and jitter from its stamps
        (:func:`~teleop_ndob_ros.core.metrics.stamp_timing`).
    :param tau_t, tau: the commands (N m) and their scenario times, s (``tau`` None when the
        bag has none).
    """

    info: RunInfo
    k: np.ndarray
    t: np.ndarray
    q_m: np.ndarray
    q: np.ndarray
    d: np.ndarray | None  # None when the bag has no slave/disturbance (a real slave)
    d_hat: np.ndarray
    notes: list[str] = field(default_factory=list)
    log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    segments: list[Segment] = field(default_factory=list)
    alignment: dict[str, Any] = field(default_factory=dict)
    slave_timing: dict[str, Any] = field(default_factory=dict)
    tau_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tau: np.ndarray | None = None
    #: each observer's estimate by name (``'ndob'``, ``'momentum'``), N m, on the rows: from
    #: ``ndob/estimates/*`` (``observer: both``), or ``d_hat`` for a run of the momentum
    #: observer alone; empty for the NDOB alone (``d_hat`` is its estimate)
    estimates: dict[str, np.ndarray] = field(default_factory=dict)
    #: the master's velocity, rad/s (None when not recorded), and the estimate the master
    #: is sent (``ndob/feedback_estimate``, N m; None in a bag without it)
    qd_m: np.ndarray | None = None
    feedback_estimate: np.ndarray | None = None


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


def _increasing(series: JointStateSeries, *, topic: str, notes: list[str]
                ) -> tuple[np.ndarray, np.ndarray]:
    """Indices of ``series`` rows in stamp order, one per stamp (the first received of
    repeated stamps), and their stamps."""
    stamp = series.stamp_ns
    order = np.argsort(stamp, kind='stable')
    if np.any(np.diff(stamp) < 0):
        notes.append(f'{topic}: stamps out of order; sorted by stamp')
    uniq, first = np.unique(stamp[order], return_index=True)
    if len(uniq) != len(stamp):
        notes.append(f'{topic}: {len(stamp) - len(uniq)} repeated stamps; the first of each '
                     'kept')
    return order[first], uniq


def gap_limit_ns(stamps: np.ndarray) -> int:
    """The longest interval of a stream interpolated across: :data:`GAP_FACTOR` of its
    median interval (so up to two consecutive lost samples are bridged)."""
    if len(stamps) < 2:
        return 0
    return int(GAP_FACTOR * float(np.median(np.diff(stamps))))


def recorded_start_ns(reader: BagReader) -> int | None:
    """The ROS time a realtime run recorded on ``rig/start_time`` (its scenario t = 0; the
    stamps are the nodes' ROS clocks), None if the bag has none."""
    name = '/' + tp.RIG_START.name
    if name not in reader.topics:
        return None
    for m in reader.messages([name]):
        t = reader.deserialize(m)
        return int(t.sec) * 1_000_000_000 + int(t.nanosec)
    return None


def _time_origin(rig: RigParams, first_ns: int, *, foreign: bool, slave_first_ns: int,
                 notes: list[str], recorded_start: int | None = None) -> int:
    """Stamp of scenario time 0: the recorded ``rig/start_time`` of a realtime run; the
    run's ``start_time_s`` when the stamps are on that sim-time base; else the first master
    stamp (ROS time of a real robot's run)."""
    if foreign:
        return slave_first_ns
    if recorded_start is not None and rig.common.timing == 'realtime':
        return recorded_start
    grid = sample_grid(rig)
    c = rig.common
    if grid.stamp_of(-1) <= first_ns <= grid.start_ns + int(c.duration_s * 1e9):
        return grid.start_ns
    notes.append(f'stamps are not on the sim-time base of the run (start_time_s = '
                 f'{c.start_time_s} s): t = 0 at the first master stamp')
    return first_ns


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
            s = reader.joint_states(topic.name)
        except BagReadError as exc:
            if 'no topic' not in str(exc):
                raise
            if topic is tp.DISTURBANCE:
                notes.append(f'no topic {topic.name} (a real slave): the estimation error '
                             'is unknown')
                continue
            need = ', '.join(t.name for t in METRIC_TOPICS if t is not tp.DISTURBANCE)
            raise AnalysisError(f'{path}: no topic {topic.name}; metrics need {need}'
                                ) from None
        if len(s.stamp_ns) == 0:
            if topic is tp.DISTURBANCE:
                # A real slave, or --slave external: the recorder subscribed, nobody published.
                notes.append(f'topic {topic.name} has no messages (a real slave): the '
                             'estimation error is unknown')
                continue
            raise AnalysisError(f'{path}: topic {topic.name} has no messages')
        series[topic.name] = s
    for topic in _OPTIONAL_TOPICS.values():  # optional: ndob/estimates/* with 'both'
        if topic.name in {t.lstrip('/') for t in reader.topics}:
            s = reader.joint_states(topic.name)
            if len(s.stamp_ns):
                series[topic.name] = s
    rig = info.rig
    master, slave = series[tp.MASTER_STATE.name], series[tp.SLAVE_STATE.name]
    if info.foreign:
        rig, _, more = _infer_timing(rig, slave)
        info.rig = rig
        notes.extend(more)
    c = rig.common
    grid = sample_grid(rig)
    slave_j, master_j = tuple(c.joints), tuple(c.master_joints)
    have_d = tp.DISTURBANCE.name in series
    field_of = {'q_m': 'position', 'q': 'position', 'd_hat': 'effort', 'd': 'effort'}
    topic_of = {'q_m': tp.MASTER_STATE.name, 'q': tp.SLAVE_STATE.name,
                'd_hat': tp.DISTURBANCE_ESTIMATE.name}
    if have_d:
        topic_of['d'] = tp.DISTURBANCE.name
    for name, topic in _OPTIONAL_TOPICS.items():
        if topic.name in series:
            topic_of[f'est_{name}'] = topic.name
            field_of[f'est_{name}'] = 'effort'
    cols: dict[str, np.ndarray] = {}
    stamps: dict[str, np.ndarray] = {}
    rows: dict[str, np.ndarray] = {}
    for key, name in topic_of.items():
        cols[key] = _columns(series[name], field_of[key], master_j if key == 'q_m' else slave_j,
                             topic=name, path=path, by_order_ok=info.foreign, notes=notes)
        if cols[key].shape[1] == 0:
            raise AnalysisError(f'{path}: topic {name} has no {field_of[key]} values')
        rows[key], stamps[key] = _increasing(series[name], topic=name, notes=notes)
    # The reference timeline: the master's samples (the trajectory the slave must track).
    ref = stamps['q_m']
    ref_log = master.t_ns[rows['q_m']]
    slave_stamps = stamps['q']
    t0 = _time_origin(rig, int(ref[0]), foreign=info.foreign,
                      slave_first_ns=int(slave_stamps[0]), notes=notes,
                      recorded_start=recorded_start_ns(reader))
    ok = np.ones(len(ref), dtype=bool)
    out: dict[str, np.ndarray] = {'q_m': cols['q_m'][rows['q_m']]}
    gaps: dict[str, int] = {}
    slave_exact = ok
    for key in ('q', 'd_hat', 'd', *(k for k in topic_of if k.startswith('est_'))):
        if key not in topic_of:
            continue
        gaps[key] = gap_limit_ns(stamps[key])
        r = interpolate_linear(ref, stamps[key], cols[key][rows[key]], gap_ns=gaps[key])
        out[key] = r.values
        ok &= r.ok
        if key == 'q':
            slave_exact = r.exact
    if not np.any(ok):
        raise AnalysisError(f'{path}: no master sample lies within the span of the slave, '
                            'estimate and disturbance samples (nothing to align)')
    for key in out:
        out[key] = out[key][ok]
    n_ref = len(ref)
    ref, ref_log = ref[ok], ref_log[ok]
    # The slave samples the kept master samples use (not those dropped for another topic).
    used = interpolate_linear(ref, slave_stamps, np.zeros((len(slave_stamps), 0)),
                              gap_ns=gaps['q']).used
    alignment: dict[str, Any] = {
        'method': 'linear interpolation in time onto master/joint_states',
        'gap_limit_s': gaps['q'] / 1e9, 'master_samples': n_ref, 'aligned': int(ok.sum()),
        'interpolated': int(np.sum(ok & ~slave_exact)),
        'slave_samples': int(len(slave_stamps)), 'slave_used': int(used.sum()),
        'slave_used_share': float(used.sum()) / max(1, len(slave_stamps))}
    if alignment['interpolated']:
        notes.append(f'{tp.SLAVE_STATE.name}: {alignment["interpolated"]} of '
                     f'{alignment["master_samples"]} master samples fall between slave stamps; '
                     f'the slave is interpolated linearly in time '
                     f'({alignment["slave_used_share"]:.1%} of its samples used)')
    dropped = n_ref - int(ok.sum())
    if dropped:
        notes.append(f'{dropped} master samples not aligned: before the first or after the '
                     'last sample of the slave, estimate or disturbance, or in a gap longer '
                     'than its gap limit')
    expected = grid.steps + 1
    # Scenario time 0 at t0 (the run's start_time, or a foreign bag's first stamp).
    grid = dataclasses.replace(grid, start_ns=t0)
    t = grid.ts_of_stamps(ref)
    if len(ref) < expected and not info.foreign:
        notes.append(f'{len(ref)} aligned samples of the {expected} the run should have '
                     f'(last at t = {t[-1]} s)')
    k = grid.nearest_ks(ref)
    initial = Gains.of(rig)
    segments = split_segments(initial, gain_changes(reader), ref_log, t,
                              since='package defaults' if info.foreign else 'run record')
    tau_t, tau = _commands(reader, ref_log, t)
    estimates = {k[4:]: v for k, v in out.items() if k[4:] in ESTIMATE_TOPICS}
    qd_m = (None if master.velocity.shape[1] == 0 else
            _columns(master, 'velocity', master_j, topic=tp.MASTER_STATE.name, path=path,
                     by_order_ok=info.foreign, notes=[])[rows['q_m']][ok])
    if not estimates and rig.ndob.observer == 'momentum':
        estimates['momentum'] = out['d_hat']
    return AlignedRun(info=info, k=k, t=t, q_m=out['q_m'], q=out['q'], d=out.get('d'),
                      d_hat=out['d_hat'], notes=notes, log_ns=ref_log, segments=segments,
                      alignment=alignment, slave_timing=_slave_timing(slave, slave_stamps),
                      tau_t=tau_t, tau=tau, estimates=estimates,
                      qd_m=qd_m,
                      feedback_estimate=out.get('est_feedback'))


def _slave_timing(slave: JointStateSeries, stamps: np.ndarray) -> dict[str, Any]:
    out = stamp_timing(stamps)
    out['repeated_stamps'] = int(len(slave.stamp_ns) - len(stamps))
    return out


def _commands(reader: BagReader, ref_log: np.ndarray, t: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """The commands ``τ`` (N m) and their scenario times: a command has no stamp, so its
    time is that of the newest master sample the recorder had received before it."""
    try:
        cmd = reader.float64_arrays(tp.SLAVE_COMMAND.name)
    except BagReadError:
        return np.zeros(0), None
    if cmd.data.shape[0] == 0:
        return np.zeros(0), None
    idx = np.searchsorted(np.maximum.accumulate(ref_log), cmd.t_ns, side='right') - 1
    keep = idx >= 0
    return t[idx[keep]], cmd.data[keep]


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
