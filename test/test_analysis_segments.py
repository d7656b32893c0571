"""Parameter changes are data: a live retune recorded on ``/parameter_events`` splits the
run's metrics into segments, each with its own gains and bounds (19)/(36); plot titles give
the gains in force over the window. Synthesized bags here; a live graph run in
``test_analysis_segments_graph.py``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _bag_helpers import Event, Stream, SynthBag, write_bag

from teleop_ndob_ros import cli
from teleop_ndob_ros.analysis.metrics import bag_metrics
from teleop_ndob_ros.analysis.plots import figure_4, load_runs
from teleop_ndob_ros.analysis.segments import GainChange, Gains, split_segments
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.scenario import bounds_for

START_NS = 1_000_000_000
MS = 1_000_000
L1 = [0.0, -2.0, 200.0, 20.0]   # not the default [0 -1; 100 10], and Hurwitz
P1 = [20.0, 0.0, 0.0, 20.0]


@pytest.fixture(scope='module')
def rig() -> Any:
    return load_rig(None, 'paper', {'common': {'duration_s': 1.0, 't_from_s': 0.2}})


def _bag(path: Path, rig: Any, events: list[Event]) -> Path:
    """1 s at 1 kHz, one stamp grid; the tracking error grows linearly in time, so each
    segment's max is at its last sample."""
    k = np.arange(1001)
    st = START_NS + k * MS
    t = k / 1000.0
    q_m = np.column_stack([np.sin(t), np.cos(t)])
    q = q_m + np.column_stack([0.01 * t, -0.02 * t])
    d = np.column_stack([1.0 + t, 2.0 - t])
    write_bag(path, rig, SynthBag(
        master=Stream(st, q_m), slave=Stream(st, q),
        estimate=Stream(st, d - 0.1 * np.column_stack([t, t]), field_name='effort'),
        disturbance=Stream(st, d, field_name='effort'), events=events))
    return path


def _declarations(rig: Any) -> list[Event]:
    """What every node publishes when it declares its parameters (before the run)."""
    return [Event(START_NS - 500 * MS, '/ndob', {'L': list(rig.ndob.L)}, new=True),
            Event(START_NS - 500 * MS, '/ttc', {'p1': list(rig.ttc.p1),
                                                'p2': list(rig.ttc.p2)}, new=True)]


def _bound(rig: Any, **gains: list[float]) -> Any:
    g = dataclasses.replace(Gains.of(rig), **{k: tuple(v) for k, v in gains.items()})
    return bounds_for(g.applied_to(rig))


def test_a_live_L_and_p1_make_three_segments_with_their_own_bounds(
        tmp_path: Path, rig: Any, capsys: pytest.CaptureFixture[str]) -> None:
    events = [*_declarations(rig),
              Event(START_NS + 400 * MS + 300_000, '/ndob', {'L': L1}),
              Event(START_NS + 600 * MS, '/slave_sim', {'L': [1.0, 0.0, 0.0, 1.0]}),  # not a gain
              Event(START_NS + 700 * MS + 1, '/ttc', {'p1': P1}),
              Event(START_NS + 800 * MS, '/ttc', {'p1': P1})]  # the same value again
    bag = _bag(tmp_path / 'retuned', rig, events)
    m = bag_metrics(bag)
    segs = m['segments']
    assert [(s['t_start_s'], s['t_end_s']) for s in segs] == [(0.0, 0.4), (0.401, 0.7),
                                                             (0.701, 1.0)]
    assert [s['L'] for s in segs] == [list(rig.ndob.L), L1, L1]
    assert [s['p1'] for s in segs] == [list(rig.ttc.p1), list(rig.ttc.p1), P1]
    assert segs[0]['since'] == 'run record' and segs[1]['since'].startswith('/ndob set L')
    b0, b1, b2 = _bound(rig), _bound(rig, L=L1), _bound(rig, L=L1, p1=P1)
    assert b0.estimation_bound != b1.estimation_bound
    for s, b in zip(segs, (b0, b1, b2)):
        assert s['bound_estimation'] == b.estimation_bound
        assert s['bound_tracking_rad'] == b.tracking_bound_rad
    # Each segment's metrics are over its own samples after t_from = 0.2 s.
    assert [s['samples'] for s in segs] == [201, 300, 300]
    np.testing.assert_allclose([s['tracking_max_rad'][0] for s in segs],
                               [0.004, 0.007, 0.01], rtol=1e-9)
    # The whole window: the loosest bound of its segments.
    assert m['bound_estimation'] == max(b.estimation_bound for b in (b0, b1, b2))
    assert m['samples'] == 801
    assert any('gains changed 2 time(s)' in n for n in m['notes'])
    rc = cli.main(['metrics', str(bag)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert 'segment 2: t = 0.401-0.7 s (/ndob set L at t = 0.401 s)' in out
    title = figure_4(load_runs([bag]), dpi=50, t_from=0.0).get_suptitle()
    assert 'L = [0 -1; 100 10] → [0 -2; 200 20] (t = 0.401 s)' in title, title
    assert 'p1 = 10 I → 20 I (t = 0.701 s)' in title, title


def test_the_bound_is_that_of_the_gains_in_force_over_the_window(tmp_path: Path,
                                                                 rig: Any) -> None:
    """L changed at 0.1 s, before t_from = 0.2 s: the metrics and (19) are those of the new L
    alone, and the title says so."""
    bag = _bag(tmp_path / 'early', rig, [Event(START_NS + 100 * MS, '/ndob', {'L': L1})])
    m = bag_metrics(bag)
    assert len(m['segments']) == 2 and m['segments'][0]['samples'] == 0
    assert m['bound_estimation'] == _bound(rig, L=L1).estimation_bound
    assert m['within_bounds']['estimation'] is True and 'notes' not in m
    title = figure_4(load_runs([bag]), dpi=50, t_from=0.2).get_suptitle()
    assert 'L = [0 -2; 200 20],' in title and '→' not in title, title
    # From t = 0 both gain sets are in the window.
    assert len([s for s in bag_metrics(bag, t_from_s=0.0)['segments'] if s['samples']]) == 2


def test_declarations_alone_leave_one_segment_and_the_numbers_unchanged(tmp_path: Path,
                                                                       rig: Any) -> None:
    plain = _bag(tmp_path / 'plain', rig, [])
    declared = _bag(tmp_path / 'declared', rig, _declarations(rig))
    a, b = bag_metrics(plain), bag_metrics(declared)
    assert len(b['segments']) == 1
    assert a == b


def test_a_change_before_the_first_sample_replaces_the_recorded_gains() -> None:
    g = Gains(L=(1.0,), p1=(2.0,), p2=(3.0,))
    log = np.array([10, 20, 30])
    segs = split_segments(g, [GainChange(5, '/ndob', {'L': (7.0,)}),
                              GainChange(20, '/ttc', {'p2': (4.0,)}),
                              GainChange(99, '/ttc', {'p2': (5.0,)})], log, log / 10)
    assert [(s.start, s.stop, s.gains.L, s.gains.p2) for s in segs] == [
        (0, 2, (7.0,), (3.0,)), (2, 3, (7.0,), (4.0,))]
    assert segs[0].since.startswith('/ndob set L before t = 1')
