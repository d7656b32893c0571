"""``teleop-ndob bench`` and ``sweep``: the harness works (not how fast it is)."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from teleop_ndob_ros.bench.harness import (
    BENCH_KEYS,
    LOCKSTEP_EXECUTORS,
    LOCKSTEP_LAYOUTS,
    REALTIME_KEYS,
    REALTIME_RATES_HZ,
    SWEEP_SIZES,
    NaiveLoop,
    paper_loop_setup,
)
from teleop_ndob_ros.core.simulation import simulate_discrete

GRAPH_PRESENT = importlib.util.find_spec('teleop_ndob_ros.graph') is not None


def teleop(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'teleop_ndob_ros.cli', *args],
                          capture_output=True, text=True, timeout=timeout, check=False,
                          env=dict(os.environ))


def test_naive_baseline_agrees_with_the_core() -> None:
    # The bench compares the core with this baseline; the comparison is fair only if both
    # compute the same run.
    _, setup = paper_loop_setup(2.0)
    naive = NaiveLoop(setup).run()
    core = simulate_discrete(setup)
    for name in ('q_m', 'q', 'tau', 'd_hat'):
        assert_allclose(naive[name], getattr(core, name), rtol=0, atol=1e-9, err_msg=name)
    assert_allclose(naive['t'], core.t, rtol=0, atol=0)


@pytest.mark.slow
def test_bench_quick_json_has_every_key(tmp_path: Path) -> None:
    # How long it takes is a figure of the machine, not a property of the harness: the
    # subprocess timeout only keeps a hang from blocking the suite.
    proc = teleop('bench', '--quick', '--json', '--out', str(tmp_path), timeout=900)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert set(BENCH_KEYS) <= set(result)
    assert json.loads((tmp_path / 'bench.json').read_text()) == result
    assert '| figure | value |' in (tmp_path / 'bench.md').read_text()
    for key in ('offline_steps_per_s', 'offline_naive_steps_per_s', 'offline_speedup_vs_naive',
                'metrics_60s_bag_s'):
        assert isinstance(result[key], float) and result[key] > 0, (key, result['errors'])
    assert set(result['sweep_scenario_steps_per_s']) == {str(b) for b in SWEEP_SIZES}
    assert all(v > 0 for v in result['sweep_scenario_steps_per_s'].values())
    lock = result['lockstep_steps_per_s']
    assert set(lock) == set(LOCKSTEP_LAYOUTS)
    assert all(set(lock[lay]) == set(LOCKSTEP_EXECUTORS) for lay in LOCKSTEP_LAYOUTS)
    rt = result['realtime']
    assert set(rt) == {str(r) for r in REALTIME_RATES_HZ}
    assert all(set(rt[r]) == set(REALTIME_KEYS) for r in rt)
    # A figure is null only when the bench says why: the graph package is absent, or the
    # quick bench's time budget ran out on a slow machine before that figure (its speed is
    # not what this test is about).
    skipped = [e for e in result['errors'] if 'out of time budget' in e]
    graph_values = {f'lockstep {lay}/{ex}': v for lay, exs in lock.items()
                    for ex, v in exs.items()}
    graph_values.update({f'realtime {r} Hz': v for r, fig in rt.items() for v in fig.values()})
    if not GRAPH_PRESENT:
        assert any('graph' in e for e in result['errors'])
    else:
        null = {name for name, v in graph_values.items() if v is None}
        unexplained = [n for n in null if not any(e.startswith(n) for e in skipped)]
        assert not unexplained, (unexplained, result['errors'])
    assert result['machine']['cores'] >= 1
    if result['recorder_msgs_per_s'] is None:
        assert any('recorder' in e for e in result['errors'])


def test_sweep_writes_table_and_heatmap_and_reports_invalid_members(tmp_path: Path) -> None:
    proc = teleop('sweep', '--scenario', 'paper_short', '--duration', '3', '--t-from', '1',
                  '--l-scale', '0.5,2', '--p-gain=-1,5,20', '--out', str(tmp_path), '--json',
                  timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['invalid'] == [0, 3]  # p = -1 I is not Hurwitz, for both L scales
    rows = list(csv.DictReader((tmp_path / 'sweep.csv').open()))
    assert len(rows) == 6
    assert [r['valid'] for r in rows] == ['False', 'True', 'True'] * 2
    rms = np.array([float(r['tracking_rms_norm_rad']) for r in rows if r['valid'] == 'True'])
    assert np.all(np.isfinite(rms)) and np.all(rms > 0)
    assert (tmp_path / 'sweep_rms.png').read_bytes()[:4] == b'\x89PNG'
    assert 'invalid' in (tmp_path / 'sweep.md').read_text()


def test_sweep_rejects_a_bad_range(tmp_path: Path) -> None:
    proc = teleop('sweep', '--l-scale', '0:4:9', '--out', str(tmp_path), timeout=60)
    assert proc.returncode == 2
    assert '--l-scale' in proc.stderr and 'log spacing' in proc.stderr


def test_max_rate_search_finds_the_highest_rung_held() -> None:
    from teleop_ndob_ros.bench.harness import MAX_MISSED_SHARE, RATE_LADDER_HZ
    from teleop_ndob_ros.bench.ratios import max_rate

    for cap in (100.0, 130.0, 600.0, 1000.0, 1200.0, 1e6):
        tried: list[float] = []

        def run(_layout: str, rate: float, cap: float = cap,
                tried: list[float] = tried) -> dict[str, float]:
            tried.append(rate)
            return {'missed_pct': 0.0 if rate <= cap else 5.0}
        found = max_rate('single', run, RATE_LADDER_HZ, MAX_MISSED_SHARE, deadline=1e18)
        held = [r for r in RATE_LADDER_HZ if r <= cap]
        assert found['max_rate_hz'] == (max(held) if held else None), cap
        assert found['complete'] and len(tried) <= 4 and len(set(tried)) == len(tried)
    # a run without a figure (it failed) counts as missed
    found = max_rate('single', lambda _l, _r: {}, RATE_LADDER_HZ, MAX_MISSED_SHARE, 1e18)
    assert found['max_rate_hz'] is None


@pytest.mark.ros
def test_baselines_measure_a_round_trip_and_a_bare_chain() -> None:
    from teleop_ndob_ros.bench.baselines import measure_bare_chain, measure_roundtrip

    rt = measure_roundtrip(0.2)
    assert rt['roundtrips'] > 0 and rt['rclpy_roundtrip_us'] > 0
    assert rt['rclpy_roundtrip_p99_us'] >= rt['rclpy_roundtrip_us']
    assert measure_bare_chain('single', 200) > 0
    cpu: dict[str, float] = {}
    assert measure_bare_chain('single', 1000, recorder=True, cpu=cpu) > 0
    # CPU time is real: some per step, and never more than the cores the run may use over
    # its wall time (within a clock tick at each of the two reads)
    assert cpu['cpu_us_per_step'] > 0
    tick_s = 1.0 / os.sysconf('SC_CLK_TCK')
    assert cpu['cpu_s'] <= len(os.sched_getaffinity(0)) * cpu['wall_s'] + 2 * tick_s


def test_cpu_bound_is_the_ratio_at_every_core_busy() -> None:
    from teleop_ndob_ros.bench.ratios import cpu_bound, ratio

    # a rig at 4,000 us of CPU a step on 2 cores steps at most 500 steps/s: beside a bare
    # chain of 1,250 steps/s its ratio cannot pass 0.4, whatever it waits for
    assert cpu_bound(2, 4000.0, 1250.0) == pytest.approx(0.4)
    # a run that used 1.6 of the 2 cores reached 0.8 of its bound
    steps_per_s = 1.6 / 4000e-6
    assert ratio(steps_per_s, 1250.0) == pytest.approx(0.8 * cpu_bound(2, 4000.0, 1250.0))
    assert cpu_bound(2, None, 1250.0) is None and cpu_bound(2, 4000.0, None) is None


def test_bare_realtime_graph_runs_the_rigs_shape_in_each_process_of_the_layout() -> None:
    # A low rate any machine holds; what is checked is the graph, not its speed: every
    # process of the layout ran (its CPU is counted), the bare recorder received the slave's
    # states and the controller's commands, and the figures are the rig's keys.
    from teleop_ndob_ros.bench.bare_realtime import measure_bare_realtime
    from teleop_ndob_ros.graph.figures import timing_figures

    out = measure_bare_realtime('sides', 100.0, 1.0)
    assert set(out['cpu_pct_per_node']) == {'robot_side', 'controller_side', 'runner'}
    assert all(v > 0 for v in out['cpu_pct_per_node'].values()), out
    assert out['achieved_hz'] and out['commands'] > 0, out
    assert out['latency_p50_us'] is not None and out['recorder_lost'] == 0
    cpus = sorted(os.sched_getaffinity(0))  # placed as a rig run's processes are
    assert out['cpu_affinity'] == ({'robot_side': cpus[:1], 'controller_side': cpus[1:2],
                                    'runner': cpus[2:] or cpus[1:2]} if len(cpus) >= 2 else {})
    assert os.sched_getaffinity(0) == set(cpus)  # the measuring process's CPUs given back
    keys = set(timing_figures([0, 10_000_000], [0, 10_000_000], [5_000_000], 10_000_000))
    assert keys <= set(out)


def test_metrics_and_anyreader_read_the_same_bag() -> None:
    from teleop_ndob_ros.bench.ratios import metrics_vs_anyreader

    out = metrics_vs_anyreader(*paper_loop_setup(1.0))
    assert out['messages'] and out['messages'] > 1000  # every topic of 1,001 samples
    assert out['ratio'] == pytest.approx(out['metrics_cpu_s'] / out['anyreader_cpu_s'])
    assert out['wall_ratio'] == pytest.approx(out['metrics_s'] / out['anyreader_s'])


@pytest.mark.parametrize('raw', [None, 30_000.0, 143_802.0, 159_153.5, 400_000.0])
def test_recorder_ladder_reaches_the_goal_rate_of_the_same_runs_writer(raw: float | None
                                                                       ) -> None:
    # The recorder's figure is the highest loss-free rung: a ladder topped below the goal
    # could never show recorder_vs_raw_mcap >= 0.5, however good the recorder.
    from teleop_ndob_ros.bench.ratios import (
        RECORDER_ABOVE_GOAL,
        RECORDER_GOAL_RATIO,
        recorder_ladder,
    )

    base = (10_000.0, 20_000.0, 40_000.0)
    ladder = recorder_ladder(base, raw)
    assert list(ladder) == sorted(set(ladder)) and set(base) <= set(ladder)
    if raw is None or RECORDER_GOAL_RATIO * raw <= base[-1]:
        assert ladder == base
        return
    goal = min(r for r in ladder if r / raw >= RECORDER_GOAL_RATIO)
    assert goal - RECORDER_GOAL_RATIO * raw < 1000.0
    # one rung above the goal: the rate achieved falls a little short of the rate asked
    assert ladder[-1] >= RECORDER_ABOVE_GOAL * goal > goal
    assert len(ladder) - len(base) in (2, 3)


def test_recorder_ratio_has_the_bare_subscribers_ceiling_beside_it() -> None:
    from teleop_ndob_ros.bench.ratios import recorder_vs_raw_mcap

    raw = {'raw_mcap_msgs_per_s': 160_000.0, 'raw_mcap_cpu_us_per_msg': 6.2}
    out = recorder_vs_raw_mcap({'recorder_msgs_per_s': 40_000.0,
                                'bare_subscriber_msgs_per_s': 80_000.0,
                                'publisher_msgs_per_s': 84_000.0}, raw)
    assert out['ratio'] == 0.25 and out['ceiling_ratio'] == 0.5
    # nothing can be recorded that was not sent: the publisher's ratio bounds both
    assert out['publisher_ratio'] == pytest.approx(0.525)
    assert out['publisher_ratio'] >= out['ceiling_ratio'] >= out['ratio']
    assert out['raw_mcap_cpu_us_per_msg'] == 6.2
    # the recorder dropped at every rung: no figure, and no ratio made up from it
    none = recorder_vs_raw_mcap({'recorder_msgs_per_s': None,
                                 'bare_subscriber_msgs_per_s': None}, raw)
    assert none['ratio'] is None and none['ceiling_ratio'] is None
