"""Realtime timing: missed periods counted on the timer's grid (from the bag's stamps and
by the node itself), the run's start time ahead of the go, and the recorder's coalescing."""

from __future__ import annotations

import numpy as np
import pytest
from _ros_helpers import Player, make_node, rig_for, spinner
from conftest import wait_for

from teleop_ndob_ros.graph.figures import grid_periods
from teleop_ndob_ros.nodes.recorder import RecorderConfig
from teleop_ndob_ros.nodes.timing import TimingStats
from teleop_ndob_ros.nodes.ttc import TtcNode

P = 1_000_000  # 1 kHz, ns
MS = 1_000_000


def _ticks(n: int, latency_ns: np.ndarray, drop: set[int], origin: int = 10**18) -> np.ndarray:
    """Stamps of a timer on the grid ``origin + k P``, each ``latency_ns[k]`` late, with the
    periods in ``drop`` missed (no tick)."""
    k = np.array([i for i in range(n) if i not in drop])
    return origin + k * P + latency_ns[k]


@pytest.mark.parametrize('seed', range(6))
def test_grid_periods_counts_the_periods_with_no_sample(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 2000
    # latency within the period: mostly small, some ticks late by 0.5-0.85 of a period
    latency = rng.integers(0, P // 20, n)
    late = rng.choice(np.arange(1, n - 1), 60, replace=False)
    latency[late] = rng.integers(P // 2 + 1, P * 85 // 100, late.size)
    drop = set(rng.choice(np.arange(1, n - 1), 25, replace=False).tolist()) - set(late.tolist())
    stamps = _ticks(n, latency, drop, origin=10**9 + int(rng.integers(0, P)))
    got = grid_periods(stamps, P)
    assert got.periods == n
    assert got.missed == len(drop)
    assert got.late == len(set(late.tolist()) - drop)
    # rounding the intervals counts a late tick as a missed period
    old = (np.diff(stamps) + P // 2) // P - 1
    assert int(old[old > 0].sum()) > len(drop)


def test_grid_periods_whatever_the_first_tick_s_latency() -> None:
    # the first tick is the latest of all: the grid still comes from the earliest ones
    latency = np.full(500, P // 50)
    latency[0] = P * 8 // 10
    stamps = _ticks(500, latency, {100, 101, 300})
    got = grid_periods(stamps, P)
    assert (got.periods, got.missed, got.late) == (500, 3, 1)


def test_timer_stats_count_skipped_due_times_not_late_ticks() -> None:
    st = TimingStats(P)
    due, now = 0, 0
    for k in range(100):
        due = k * P if k < 50 else (k + 3) * P  # three periods skipped after tick 49
        now = due + (P * 6 // 10 if k % 2 else P // 100)  # every other tick 0.6 P late
        st.tick(now, realtime=True, due_ns=due)
    assert (st.missed_deadlines, st.skipped_samples) == (1, 3)
    # without the due times, the intervals are all the node has: each late tick counts
    st2 = TimingStats(P)
    for k in range(100):
        st2.tick(k * P + (P * 6 // 10 if k % 2 else 0), realtime=True)
    assert st2.skipped_samples == 50  # every late tick (k odd)


def test_a_node_does_not_tick_before_the_start_time(ros_context, executor, tmp_path):
    rig = rig_for('paper', common={'timing': 'realtime', 'rate_hz': 200.0, 'duration_s': 30.0})
    go = Player(ros_context, 'go')
    executor.add_node(go)
    ttc = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    start = go.start(go.get_clock().now().nanoseconds + 1_500 * MS)
    wait_for(lambda: ttc.start_ros_ns == start, 10.0, what='the start time',
             spin=spinner(executor))
    assert ttc.stats.ticks == 0 or ttc.tick_ns >= start
    wait_for(lambda: ttc.stats.ticks > 5, 15.0, what='ticks after the start time',
             spin=spinner(executor))
    assert ttc.tick_ns >= start
    # no tick before the start: at most one a period since it, plus the first
    assert ttc.stats.ticks <= (ttc.tick_ns - start) // ttc.period_ns + 2


def test_recorder_coalescing_is_bounded() -> None:
    assert RecorderConfig(out_dir='x', take_coalesce_s=0.01).take_coalesce_s == 0.01
    with pytest.raises(ValueError, match=r'take_coalesce_s must be in \[0, 0.1\] s, got 0.5'):
        RecorderConfig(out_dir='x', take_coalesce_s=0.5)


def test_each_max_rate_rung_lasts_enough_periods_to_see_a_tenth_of_a_percent(monkeypatch
                                                                            ) -> None:
    from types import SimpleNamespace

    from teleop_ndob_ros.bench import harness

    asked: dict[float, float] = {}

    def fake_run(*, timing: str, duration_s: float, rate_hz: float, layout: str | None,
                 executor: str) -> SimpleNamespace:
        asked[rate_hz] = duration_s
        return SimpleNamespace(realtime={'missed_pct': 0.0 if rate_hz <= 250 else 5.0})
    monkeypatch.setattr(harness, '_run_graph', fake_run)
    st = harness.BenchSettings(offline_s=1, naive_s=1, sweep_s=1, lockstep_s=1, realtime_s=1,
                               recorder_s=1, recorder_rates=(1,), bag_s=1, budget_s=1,
                               max_rate_s=3.0, ratio_layouts=('sides',))
    errors: list[str] = []
    out = harness.measure_max_rates(st, None, {}, errors, deadline=float('inf'))
    assert out['sides']['max_rate_hz'] == 250.0 and not errors
    for rate, duration in asked.items():
        # 0.1 % of the periods is at least 3 of them, and never shorter than max_rate_s
        assert duration * rate >= 1000 * 3 - 1e-6 and duration >= st.max_rate_s
    assert out['sides']['durations_s'] == {f'{r:g}': d for r, d in asked.items()}


@pytest.mark.parametrize('ppm', [-100.0, 0.0, 30.0, 100.0])
def test_grid_periods_follow_the_system_clock_s_drift(ppm: float) -> None:
    # stamps on system time drifting against the timer's steady clock: 100 ppm over
    # 20,000 periods is 2 periods of phase
    rng = np.random.default_rng(int(ppm) % 97)
    n = 20_000
    latency = rng.integers(0, P // 20, n)
    late = rng.choice(np.arange(1, n - 1), 100, replace=False)  # 0.5 %: 0.6-0.8 P late
    latency[late] = rng.integers(P * 6 // 10, P * 8 // 10, late.size)
    drop = set(rng.choice(np.arange(1, n - 1), 40, replace=False).tolist()) - set(late.tolist())
    steady = _ticks(n, latency, drop, origin=0)
    stamps = 10**18 + np.rint(steady * (1 + ppm * 1e-6)).astype(np.int64)
    got = grid_periods(stamps, P)
    assert (got.periods, got.missed) == (n, len(drop))
    assert got.late == len(set(late.tolist()) - drop)
