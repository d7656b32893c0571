"""Each bench figure beside its same-run baseline (:mod:`.baselines`) and the ratio.

Every function returns a dict holding the absolute figure, the baseline and the ratio, so
that a figure from a slow or busy machine can still be compared with one from another.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from . import bag_baselines, baselines


def ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return None
    return a / b


#: the issue's goal for ``lockstep_efficiency`` (issue 12)
LOCKSTEP_EFFICIENCY_GOAL = 0.7


def cpu_bound(cores: int, rig_cpu_us_per_step: float | None,
              bare_steps_per_s: float | None) -> float | None:
    """The highest ``lockstep_efficiency`` a rig spending ``rig_cpu_us_per_step`` of CPU
    (all its processes) on a step can reach on ``cores`` CPUs beside a bare chain of
    ``bare_steps_per_s``: even with every core busy it steps at most ``cores /
    cpu_per_step``. Its achieved ratio over this bound is the share of the cores it used."""
    if not rig_cpu_us_per_step or rig_cpu_us_per_step <= 0:
        return None
    return ratio(cores * 1e6 / rig_cpu_us_per_step, bare_steps_per_s)


def lockstep_efficiency(layouts: Sequence[str], lockstep: dict[str, dict[str, float | None]],
                        steps: int, errors: list[str], deadline: float,
                        rig_cpu_us: Mapping[str, float] | None = None
                        ) -> dict[str, dict[str, float | None]]:
    """Per layout: lockstep steps/s (events executor), the bare chain's steps/s in the same
    layout, and their ratio (``ratio``, the issue's figure); and the same bare chain with a
    bare recorder beside the coordinator (``bare_chain_with_recorder_steps_per_s``: every
    message also delivered to the runner's process, as the rig's recorder has it) and the
    ratio to that (``ratio_with_recorder``).

    Beside them the CPU of a step, every process together (us): the rig's
    (``rig_cpu_us_per_step``, from ``rig_cpu_us``) and each bare chain's; ``cpu_bound``, the
    highest ratio the rig's CPU per step allows on the ``cores`` this process may use
    (:func:`cpu_bound`); and ``rig_cpu_us_per_step_at_goal``, the CPU per step at which that
    bound is :data:`LOCKSTEP_EFFICIENCY_GOAL`."""
    cores = len(os.sched_getaffinity(0))
    out: dict[str, dict[str, float | None]] = {}
    for lay in layouts:
        fig = (lockstep.get(lay) or {}).get('events')
        bare: dict[bool, float | None] = {False: None, True: None}
        cpu: dict[bool, dict[str, float]] = {False: {}, True: {}}
        for rec in (False, True):
            if time.monotonic() > deadline:
                errors.append(f'lockstep_efficiency {lay}: skipped, out of time budget')
                break
            try:
                bare[rec] = baselines.measure_bare_chain(lay, steps, recorder=rec,
                                                         cpu=cpu[rec])
            except Exception as exc:
                errors.append(f'lockstep_efficiency {lay}: {type(exc).__name__}: {exc}')
        rig_cpu = (rig_cpu_us or {}).get(lay)
        b = bare[False]
        goal_cpu = ratio(cores * 1e6, LOCKSTEP_EFFICIENCY_GOAL * b if b else None)
        out[lay] = {'lockstep_steps_per_s': fig, 'bare_chain_steps_per_s': bare[False],
                    'ratio': ratio(fig, bare[False]),
                    'bare_chain_with_recorder_steps_per_s': bare[True],
                    'ratio_with_recorder': ratio(fig, bare[True]),
                    'rig_cpu_us_per_step': rig_cpu,
                    'bare_chain_cpu_us_per_step': cpu[False].get('cpu_us_per_step'),
                    'bare_chain_with_recorder_cpu_us_per_step':
                        cpu[True].get('cpu_us_per_step'),
                    'cores': float(cores), 'cpu_bound': cpu_bound(cores, rig_cpu, bare[False]),
                    'rig_cpu_us_per_step_at_goal': goal_cpu}
    return out


def max_rate(layout: str, run: Callable[[str, float], dict[str, Any]],
             ladder: Sequence[float], max_missed_share: float, deadline: float,
             start: float = 1000.0) -> dict[str, Any]:
    """The highest rate of ``ladder`` held with at most ``max_missed_share`` of the periods
    missed: a binary search over the ladder from ``start`` (a rate held moves up, a rate
    missed moves down).

    :param run: ``(layout, rate_hz) -> realtime figures`` (``missed_pct``).
    :return: ``max_rate_hz`` (None if even the lowest rung missed), ``tried``: rate ->
        missed_pct.
    """
    lo, hi = -1, len(ladder)  # ladder[lo] held, ladder[hi] missed
    i = min(range(len(ladder)), key=lambda j: abs(ladder[j] - start))
    tried: dict[str, float | None] = {}
    while lo + 1 < hi and time.monotonic() < deadline:
        figures = run(layout, float(ladder[i]))
        pct = figures.get('missed_pct')
        tried[f'{ladder[i]:g}'] = pct
        if pct is not None and pct / 100.0 <= max_missed_share:
            lo = i
        else:
            hi = i
        i = (lo + hi) // 2
    return {'max_rate_hz': float(ladder[lo]) if lo >= 0 else None, 'tried': tried,
            'complete': lo + 1 >= hi}


#: the issue's goal for ``recorder_vs_raw_mcap``: the recorder ladder always tries this
#: share of the same run's bare mcap writer
RECORDER_GOAL_RATIO = 0.5
#: ... and this multiple of the goal rate (:func:`recorder_ladder`)
RECORDER_ABOVE_GOAL = 1.1


def measure_raw_mcap(n: int) -> dict[str, float]:
    """The bare mcap writer on ``n`` of the recorder benchmark's messages: msg/s and CPU us
    per message."""
    with tempfile.TemporaryDirectory() as tmp:
        raw, raw_cpu_us = bag_baselines.measure_raw_mcap(n, Path(tmp))
    return {'raw_mcap_msgs_per_s': raw, 'raw_mcap_cpu_us_per_msg': raw_cpu_us}


def recorder_ladder(rates: Sequence[float], raw_msgs_per_s: float | None) -> tuple[float, ...]:
    """The recorder benchmark's rates: ``rates``, and, above the highest of them, the rate at
    which ``recorder_vs_raw_mcap`` would reach :data:`RECORDER_GOAL_RATIO` of the same run's
    bare mcap writer (rounded up to 1000 msg/s), the geometric mean of the two, and
    :data:`RECORDER_ABOVE_GOAL` times the goal: the figure is the rate a loss-free rung
    achieved, which on a busy machine falls a little short of the rate asked (measured:
    68,103 msg/s at 69,000 asked, the publisher sharing two cores with the recorder), so the
    ladder is never capped below the goal."""
    base = sorted(set(rates))
    if raw_msgs_per_s is None or not math.isfinite(raw_msgs_per_s) or not base:
        return tuple(base)
    goal = math.ceil(RECORDER_GOAL_RATIO * raw_msgs_per_s / 1000.0) * 1000.0
    top = base[-1]
    if goal <= top:
        return tuple(base)
    mid = round(math.sqrt(top * goal) / 1000.0) * 1000.0
    above = math.ceil(RECORDER_ABOVE_GOAL * goal / 1000.0) * 1000.0
    return tuple(sorted({*base, *((mid,) if top < mid < goal else ()), goal, above}))


def recorder_vs_raw_mcap(rec: dict[str, Any] | None, raw: dict[str, float]
                         ) -> dict[str, float | None]:
    """The recorder's loss-free msg/s beside the bare mcap writer's on the same messages
    (and the writer's CPU per message); ``ceiling_ratio``: a bare rclpy subscriber's (the
    recorder's take path, no writing) loss-free msg/s on the same publisher over the same
    writer's, the highest ratio the ladder could show for any rclpy recorder in this run;
    ``publisher_ratio``: the benchmark publisher's highest achieved send rate (at any rung,
    beside the recorder or the bare subscriber) over the writer's: no recorder can record
    more than was sent."""
    fig = (rec or {}).get('recorder_msgs_per_s')
    bare = (rec or {}).get('bare_subscriber_msgs_per_s')
    sent = (rec or {}).get('publisher_msgs_per_s')
    raw_rate = raw.get('raw_mcap_msgs_per_s')
    return {'recorder_msgs_per_s': fig, **raw, 'ratio': ratio(fig, raw_rate),
            'bare_subscriber_msgs_per_s': bare, 'ceiling_ratio': ratio(bare, raw_rate),
            'publisher_msgs_per_s': sent, 'publisher_ratio': ratio(sent, raw_rate),
            'goal_ratio': RECORDER_GOAL_RATIO}


def recorder_vs_bare_subscriber(rec: dict[str, Any], raw: Mapping[str, float | None]
                                ) -> dict[str, float | None]:
    """The recorder beside a bare rclpy subscriber on the same publisher: loss-free msg/s
    and their ratio; CPU us per message, ``cpu_ratio`` = bare / recorder (1: the recorder
    costs no more than taking the messages); ``raw_mcap_vs_bare_subscriber_cpu`` = the mcap
    writer's CPU per message / the bare subscriber's: the highest ``recorder_vs_raw_mcap``
    any rclpy recorder could reach, were its writing free."""
    bare_us = rec.get('bare_subscriber_cpu_us_per_msg')
    return {'recorder_msgs_per_s': rec.get('recorder_msgs_per_s'),
            'bare_subscriber_msgs_per_s': rec.get('bare_subscriber_msgs_per_s'),
            'ratio': ratio(rec.get('recorder_msgs_per_s'),
                           rec.get('bare_subscriber_msgs_per_s')),
            'recorder_cpu_us_per_msg': rec.get('recorder_cpu_us_per_msg'),
            'bare_subscriber_cpu_us_per_msg': bare_us,
            'cpu_ratio': ratio(bare_us, rec.get('recorder_cpu_us_per_msg')),
            'raw_mcap_vs_bare_subscriber_cpu': ratio(raw.get('raw_mcap_cpu_us_per_msg'),
                                                     bare_us),
            'publisher_msgs_per_s': rec.get('publisher_msgs_per_s')}


def metrics_vs_anyreader(rig: Any, setup: Any) -> dict[str, float | None]:
    """``bag_metrics`` on a recorded offline run of ``setup`` (the resolved ``rig``) beside
    rosbags' AnyReader deserialising the same bag (both in seconds, scaled to a 60 s bag).

    The ratio is of CPU seconds: both are one thread on a file in the page cache, and on a
    shared machine the wall times of two measurements a few seconds apart can differ 3x
    with the load (measured: wall ratios 0.05-0.11 in one minute, CPU ratios steady); the
    wall times are kept beside it. ``bag_metrics`` is timed on its second call (the first
    imports scipy's modules for the bounds: 1.2 s of CPU against 0.4-0.5 s after, measured).
    """
    from ..analysis.metrics import bag_metrics
    from ..analysis.record import record_result
    from ..core.simulation import simulate_discrete

    duration_s = rig.common.duration_s
    res = simulate_discrete(setup)
    with tempfile.TemporaryDirectory() as tmp:
        path = record_result(res, rig, Path(tmp) / 'bag', scenario='paper')
        # once untimed: the modules it imports where used (scipy's for the bounds, ~0.4 s
        # of CPU) are not its work, as AnyReader's import is outside that timing
        bag_metrics(path)
        w0, c0 = time.perf_counter(), time.process_time()
        bag_metrics(path)
        metrics_s, metrics_cpu = time.perf_counter() - w0, time.process_time() - c0
        reader_s, n, reader_cpu = bag_baselines.measure_anyreader(Path(path))
    scale = 60.0 / duration_s
    return {'metrics_s': metrics_s * scale, 'anyreader_s': reader_s * scale,
            'metrics_cpu_s': metrics_cpu * scale, 'anyreader_cpu_s': reader_cpu * scale,
            'messages': float(n), 'ratio': ratio(metrics_cpu, reader_cpu),
            'wall_ratio': ratio(metrics_s, reader_s)}
