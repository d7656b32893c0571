"""The timing figures of a realtime run, from its bag (:func:`realtime_figures`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import topics
from ..core.grid import period_ns_for
from ..params import RigParams
from .result import RunResult


def realtime_figures(bag: str | os.PathLike[str], rig: RigParams,
                     diagnostics: dict[str, dict[str, str]] | None = None,
                     published: int | None = None) -> dict[str, Any]:
    """Timing of a realtime run from its bag (ROS wall clock timeline).

    * ``achieved_hz``: slave samples per second of wall time (slave_sim publishes one per
      tick);
    * ``period_p99_us`` / ``jitter_p99_us``: p99 of the interval between slave samples as
      received by the recorder, and of its deviation from the period;
    * ``missed_deadlines`` / ``missed_pct``: periods of the slave's timer with no slave
      sample (:func:`grid_periods`: each sample in the period of the timer's grid it came
      in; a tick late within its own period is no miss, one later than its period is);
    * ``late_pct``: samples more than half a period after the start of their period (the
      jitter a miss count does not show; before, each of them was counted as a miss);
    * ``latency_p50_us`` / ``latency_p99_us``: state -> command latency: for each command,
      the time since the newest slave sample arrived (both as received by the recorder; the
      path runs through NDOB and TTC, each on its own timer);
    * ``nodes``: per node, the timing keys of its last ``diagnostics`` (its own timer's view).
    * ``recorder_lost``: slave samples published (``published``, slave_sim's own count) but
      not in the bag; when some were lost, ``achieved_hz`` counts the published ones and
      ``missed_deadlines`` leaves the lost ones out, so a recorder stall does not pass for
      a slow rig.
    """
    from ..bag.reader import BagReader

    period_ns = period_ns_for(rig.common.rate_hz)
    with BagReader(bag) as reader:
        state = reader.joint_states(topics.SLAVE_STATE.name)
        try:
            cmd_t = reader.float64_arrays(topics.SLAVE_COMMAND.name).t_ns
        except Exception:  # no command at all
            cmd_t = np.zeros(0, np.int64)
        if diagnostics is None:
            diagnostics = last_diagnostics(reader)
    out = timing_figures(state.t_ns, state.stamp_ns, cmd_t, period_ns, published=published)
    out['nodes'] = diagnostics
    return out


def timing_figures(t_ns: Any, stamp_ns: Any, cmd_t_ns: Any, period_ns: int,
                   published: int | None = None) -> dict[str, Any]:
    """The keys of :func:`realtime_figures` but ``nodes``, from arrays: the slave samples'
    receive times ``t_ns`` and stamps ``stamp_ns``, and the commands' receive times
    ``cmd_t_ns`` (ns, as one subscriber received them; the bench's bare realtime graph
    computes its figures here too, :mod:`teleop_ndob_ros.bench.baselines`).

    :param published: slave samples published, when known (``recorder_lost``).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    cmd_t = np.asarray(cmd_t_ns, dtype=np.int64)
    out: dict[str, Any] = {}
    if t.size >= 2:
        span = (t[-1] - t[0]) / 1e9
        out['achieved_hz'] = float((t.size - 1) / span) if span > 0 else None
        iv = np.diff(t)
        out['period_p99_us'] = float(np.percentile(iv, 99) / 1e3)
        out['jitter_p99_us'] = float(np.percentile(np.abs(iv - period_ns), 99) / 1e3)
        grid = grid_periods(stamp_ns, period_ns)
        missed = grid.missed
        lost = max(0, published - t.size) if published is not None else 0
        if lost and span > 0 and published is not None:
            out['achieved_hz'] = float((published - 1) / span)
            missed = max(0, missed - lost)
        out['recorder_lost'] = lost
        out['missed_deadlines'] = missed
        out['missed_pct'] = float(100.0 * missed / max(1, grid.periods))
        out['late_pct'] = float(100.0 * grid.late / max(1, t.size))
    else:
        out.update(achieved_hz=None, period_p99_us=None, jitter_p99_us=None,
                   missed_deadlines=None, missed_pct=None)
    if t.size and cmd_t.size:
        # each command -> the newest slave sample that had arrived before it
        idx = np.searchsorted(t, cmd_t, side='right') - 1
        ok = idx >= 0
        lat = (cmd_t[ok] - t[idx[ok]]) / 1e3
        out['latency_p50_us'] = float(np.percentile(lat, 50)) if lat.size else None
        out['latency_p99_us'] = float(np.percentile(lat, 99)) if lat.size else None
    else:
        out['latency_p50_us'] = out['latency_p99_us'] = None
    out['commands'] = int(cmd_t.size)
    return out


#: samples per block of :func:`grid_periods` (0.25 s at 1 kHz: the clocks' slew in a block is
#: microseconds)
GRID_BLOCK = 250


@dataclass(frozen=True)
class GridPeriods:
    """The periods a timer's samples fall in (:func:`grid_periods`).

    :param periods: periods from the first sample's to the last's.
    :param missed: periods of those with no sample.
    :param late: samples more than half a period after the start of their period.
    """

    periods: int
    missed: int
    late: int


def grid_periods(stamps_ns: Any, period_ns: int, block: int = GRID_BLOCK) -> GridPeriods:
    """The missed periods of a timer from its samples' stamps.

    A timer's ticks fall on a fixed grid (rcl keeps ``next_call_time`` on multiples of the
    period and skips the periods a late tick overran), each tick late by its latency, never
    early. The grid's phase is the one of the ticks' phases (stamp mod period) after which
    their summed lateness is least (with most ticks on time and some late, the phase of the
    least late ticks), and each period begins an eighth of a period before it. Each sample
    is in the period it came in; a period with none is missed (a tick more than 7/8 of a
    period late is in the next period: its own had none). Rounding the interval between
    two stamps instead counted a tick late by more than half a period as a miss even when
    every period had its sample (at 1 kHz: every tick 0.5 ms late).

    The stamps are system time and the timer runs on the steady clock, which NTP slews one
    against the other (tens of ppm: at 1 kHz a period of phase a minute), so the phase is
    found again every ``block`` samples (consecutive blocks share one sample).

    :param stamps_ns: (N,) int ns, increasing.
    """
    st = np.asarray(stamps_ns, dtype=np.int64)
    if st.size < 2:
        return GridPeriods(periods=int(st.size), missed=0, late=0)
    periods = missed = late = 0
    starts = range(0, st.size - 1, block)
    for b0 in starts:
        seg = st[b0:b0 + block + 1]
        rel = seg - seg[0]
        phase = np.sort(rel % period_ns)
        # summed lateness after phase[j]: sum(phase) - n phase[j] + j period (the j
        # earlier phases wrap around)
        j = np.arange(phase.size)
        least = int(phase[int(np.argmin(j * period_ns - phase.size * phase))])
        # each period begins an eighth before the least late ticks: the slew within a
        # block and their own jitter never put an on-time tick into the period before
        origin = least - period_ns // 8
        slot = (rel - origin) // period_ns
        n_periods = int(slot[-1] - slot[0] + 1)
        periods += n_periods - (1 if b0 else 0)  # the shared first sample's period
        missed += n_periods - int(np.unique(slot).size)
        own = rel if b0 + block + 1 >= st.size else rel[:-1]  # the shared last: the next's
        after = (own - origin) % period_ns - (least - origin)  # lateness, slew-proof
        late += int(np.count_nonzero(after > period_ns // 2))
    return GridPeriods(periods=periods, missed=missed, late=late)


_DIAG_KEYS = ('ticks', 'period_p99_us', 'jitter_p99_us', 'missed_deadlines',
              'skipped_samples', 'input_age_p99_us', 'watchdog_trips', 'fatal')


def last_diagnostics(reader: Any) -> dict[str, dict[str, str]]:
    """The timing keys of each node's last ``diagnostics`` status in a bag."""
    out: dict[str, dict[str, str]] = {}
    try:
        msgs = list(reader.messages([topics.DIAGNOSTICS.name]))
    except Exception:
        return out
    for m in msgs:
        arr = reader.deserialize(m)
        for st in arr.status:
            vals = {kv.key: kv.value for kv in st.values}
            out[st.name] = {k: vals[k] for k in _DIAG_KEYS if k in vals}
    return out


def add_realtime_figures(result: RunResult, bag: Path, rig: RigParams) -> None:
    """Realtime: :attr:`RunResult.realtime` from the bag, with the metrics' tracking RMS and
    the CPU share of each process; an error there is reported in it, never raised."""
    try:
        sim = result.traffic.get('slave_sim', {})
        result.realtime = realtime_figures(
            bag, rig, published=sim.get('published.' + topics.SLAVE_STATE.name))
        if result.metrics is not None:
            result.realtime['tracking_rms_rad'] = result.metrics.get('tracking_rms_rad')
        result.realtime['cpu_pct_per_node'] = dict(result.cpu_pct)
        if result.cpu_affinity:
            result.realtime['cpu_affinity'] = dict(result.cpu_affinity)
    except Exception as exc:
        result.realtime = {'error': f'{type(exc).__name__}: {exc}'}
