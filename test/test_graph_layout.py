"""Process layouts (``--layout per-node|sides|single``) and the realtime rate check.

The layout only moves nodes between processes: a lockstep run in ``sides`` equals the
offline loop as the other layouts do; a realtime run calibrates before it starts, keeps its
figures in the result and the bag, and ``--strict-rate`` judges the missed periods. No
assertion depends on the machine's speed: the realtime run is at 100 Hz and is judged on
what it reports, not on the rate it achieved."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.graph.calibrate import (
    REALTIME_SHARE,
    STEPS_PER_HOP,
    estimate,
    missed_periods,
    missed_text,
    strict_rate_error,
    suggest_rate,
)
from teleop_ndob_ros.graph.layout import (
    LAYOUTS,
    ROBOT_SIDE,
    LayoutError,
    ProcessGroup,
    cpu_placement,
    group_command,
    process_groups,
    resolve_layout,
)
from teleop_ndob_ros.graph.placement import RunPlacement
from teleop_ndob_ros.graph.runner import RunError, run_graph
from teleop_ndob_ros.nodes.host import HostArgsError, parse_nodes
from teleop_ndob_ros.params import NODE_NAMES
from teleop_ndob_ros.scenario import loop_setup

ALL = list(NODE_NAMES)


# -- which process hosts which node ----------------------------------------------------------
def test_every_layout_hosts_every_node_once() -> None:
    for layout in LAYOUTS:
        groups = process_groups(layout, ALL)
        hosted = [n for g in groups for n in g.nodes]
        assert len(hosted) == len(set(hosted))
        assert set(hosted) == (set() if layout == 'single' else set(ALL)), layout
    sides = {g.name: g.nodes for g in process_groups('sides', ALL)}
    assert sides == {'robot_side': ('human_force', 'master_sim', 'slave_sim'),
                     'controller_side': ('ndob', 'ttc', 'link')}
    # --hosts netns: the sides are the network's (graph/netns.py)
    network = {g.name: g.nodes for g in process_groups('sides', ALL, network_sides=True)}
    assert network == {'master_side': ('human_force', 'master_sim'),
                       'slave_side': ('slave_sim', 'ndob', 'ttc', 'link')}


def test_sides_leave_out_the_nodes_that_do_not_run() -> None:
    # an external slave driver: no slave_sim; a replayed master: no human_force, master_sim
    groups = process_groups('sides', ['ndob', 'ttc'])
    assert groups == [ProcessGroup('controller_side', ('ndob', 'ttc'))]
    assert process_groups('sides', ['human_force', 'master_sim', 'ndob', 'ttc'])[0].nodes == (
        'human_force', 'master_sim')


# -- which CPUs each process runs on (cpu_affinity: auto) ---------------------------------
@pytest.mark.parametrize('layout, network', [('sides', False), ('per-node', False),
                                             ('sides', True)])
@pytest.mark.parametrize('allowed', [{0, 1}, {2, 5, 7, 9}, {1, 3, 4}])
def test_each_side_gets_a_cpu_of_its_own_and_the_runner_the_rest(
        layout: str, network: bool, allowed: set[int]) -> None:
    groups = process_groups(layout, ALL, network_sides=network)
    placed = cpu_placement(groups, allowed)
    assert placed is not None
    children, runner = placed
    cpus = sorted(allowed)
    assert set(children) == {g.name for g in groups}
    for g in groups:  # the robot side (or the network's master side) on the lowest CPU
        robot = all(n in ROBOT_SIDE for n in g.nodes)
        assert children[g.name] == {cpus[0] if robot else cpus[1]}, g
    # the runner: the CPUs no side has, or with two CPUs the controller side's
    assert runner == (set(cpus[2:]) or {cpus[1]})
    assert runner <= allowed


def test_nothing_is_placed_on_one_cpu_or_in_one_process() -> None:
    assert cpu_placement(process_groups('sides', ALL), {3}) is None
    assert cpu_placement(process_groups('single', ALL), {0, 1}) is None


def test_the_runner_side_of_the_placement(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    groups = process_groups('sides', ALL)
    monkeypatch.setattr('os.sched_getaffinity', lambda pid: {4, 6})
    run = RunPlacement(SimpleNamespace(timing='realtime', cpu_affinity='auto'), groups)
    assert run.children == {'robot_side': {4}, 'controller_side': {6}} and run.runner == {6}
    assert run.env('robot_side', {'A': '1'}) == {'A': '1', 'TELEOP_NDOB_CPUS': '4'}
    assert run.env('other', {'A': '1'}) == {'A': '1'}
    assert run.describe() == ('robot_side on CPU 4, controller_side on CPU 6, '
                              'runner on CPU 6')
    # the kernel's view of each process decides: one not where it was placed is named
    monkeypatch.setattr('teleop_ndob_ros.nodes.rt.process_affinity',
                        lambda pid: {4, 6} if pid == 11 else {6})
    actual, wrong = run.read_back([('robot_side', 11), ('controller_side', 12)])
    assert actual == {'robot_side': [4, 6], 'controller_side': [6], 'runner': [6]}
    assert wrong == ['robot_side: placed on CPU 4, but its threads may run on 4,6']
    assert run.record_text(actual) == 'robot_side: 4,6; controller_side: 6; runner: 6'
    for common in (SimpleNamespace(timing='realtime', cpu_affinity=''),
                   SimpleNamespace(timing='lockstep', cpu_affinity='auto')):
        off = RunPlacement(common, groups)
        assert (off.children, off.runner, off.not_placed) == ({}, None, None)
        assert off.env('robot_side', {'A': '1'}) == {'A': '1'} and off.take() is None
        assert off.describe() is None  # nothing asked, nothing said
    monkeypatch.setattr('os.sched_getaffinity', lambda pid: {2})
    one = RunPlacement(SimpleNamespace(timing='realtime', cpu_affinity='auto'), groups)
    assert one.children == {} and one.not_placed is not None and 'CPU 2 only' in one.not_placed
    assert one.describe() == one.not_placed
    single = RunPlacement(SimpleNamespace(timing='realtime', cpu_affinity='auto'), [])
    assert single.not_placed is None and single.describe() is None  # layout single


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason='needs two CPUs')
def test_the_runner_takes_its_cpus_and_gives_them_back() -> None:
    from types import SimpleNamespace

    from teleop_ndob_ros.nodes import rt

    before = os.sched_getaffinity(0)
    run = RunPlacement(SimpleNamespace(timing='realtime', cpu_affinity='auto'),
                       process_groups('sides', ALL))
    assert run.runner is not None
    try:
        assert run.take() is None
        assert rt.process_affinity(os.getpid()) == run.runner
    finally:
        run.restore()
    assert os.sched_getaffinity(0) == before == rt.process_affinity(os.getpid())


def test_layout_defaults_and_the_old_flag() -> None:
    assert resolve_layout(None, single_process=True, timing='lockstep') == 'single'
    assert resolve_layout('single', single_process=True, timing='realtime') == 'single'
    assert resolve_layout(None, single_process=False, timing='lockstep') in LAYOUTS
    assert resolve_layout(None, single_process=False, timing='realtime') in LAYOUTS
    # with SROS2 the default is a layout that runs with an enclave per process
    secure = resolve_layout(None, single_process=False, timing='realtime', security=True)
    assert secure in LAYOUTS and secure != 'sides'
    with pytest.raises(LayoutError, match='--single-process is --layout single; it '
                       'contradicts --layout sides'):
        resolve_layout('sides', single_process=True, timing='realtime')
    with pytest.raises(LayoutError, match=r"--layout 'two': expected one of"):
        resolve_layout('two', single_process=False, timing='realtime')
    with pytest.raises(RunError, match='contradicts'):
        run_graph(load_rig(None, 'paper'), layout='per-node', single_process=True)


def test_a_side_runs_the_host_and_a_lone_node_its_own_module() -> None:
    side = ProcessGroup('controller_side', ('ndob', 'ttc'))
    cmd = group_command(side, 'p.yaml', security=False)
    assert cmd[1:5] == ['-m', 'teleop_ndob_ros.nodes.host', '--nodes', 'ndob,ttc']
    assert cmd[-2:] == ['--params-file', 'p.yaml']
    lone = group_command(ProcessGroup('ttc', ('ttc',)), 'p.yaml', security=True)
    assert lone[1:3] == ['-m', 'teleop_ndob_ros.nodes.ttc'] and '--enclave' in lone
    with pytest.raises(LayoutError, match='own SROS2 enclave'):
        group_command(side, 'p.yaml', security=True)


@pytest.mark.parametrize(('text', 'match'), [
    ('', 'expected a comma-separated list'),
    ('ndob,bogus', r"unknown node\(s\) \['bogus'\]"),
    ('ttc,ttc', 'a node named twice')])
def test_host_refuses_a_bad_node_list(text: str, match: str) -> None:
    with pytest.raises(HostArgsError, match=match):
        parse_nodes(text)


def test_host_exits_2_naming_a_bad_node_list() -> None:
    p = subprocess.run([sys.executable, '-m', 'teleop_ndob_ros.nodes.host', '--nodes',
                        'ndob,nope'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "unknown node(s) ['nope']" in p.stderr


# -- the rate check ------------------------------------------------------------------------
def test_the_advice_names_the_estimate_a_better_layout_and_a_rate() -> None:
    hop_us = 10.0
    cal = estimate(hop_us, 'per-node', 1000.0, 100)
    holds = cal.holds_hz
    known = {k: v for k, v in holds.items() if v is not None}
    if not known:
        pytest.skip('no bench constants in calibrate.STEPS_PER_HOP')
    # a slower machine (larger hop cost) holds proportionally less
    slow = estimate(4 * hop_us, 'per-node', 1000.0, 100)
    for k, v in known.items():
        assert slow.holds_hz[k] == pytest.approx(v / 4)
    best = max(known, key=lambda k: known[k])
    rate = 1.5 * known[best]
    cal = estimate(hop_us, min(known, key=lambda k: known[k]), rate, 100)
    assert cal.held is False
    line = cal.advice()
    assert line is not None and '\n' not in line
    assert line.startswith(f'this machine holds about {cal.holds_hz[cal.layout]:,.0f} Hz in '
                           f'layout {cal.layout}')
    assert f'{rate:g} Hz will miss periods' in line
    assert f'--rate {suggest_rate(cal.holds_hz[cal.layout] or 0)}' in line
    ok = estimate(hop_us, best, 0.5 * known[best], 100)
    assert ok.held is True and ok.advice() is None


def test_suggested_rates_are_round_and_below_the_estimate() -> None:
    for est, want in ((480, 400), (1400, 1000), (95, 80), (3000, 2000), (7000, 6000)):
        assert suggest_rate(est) == want
        assert suggest_rate(est) <= est


def test_missed_periods_from_the_slave_diagnostics() -> None:
    diag = {'slave_sim': {'ticks': '990', 'skipped_samples': '10'}}
    assert missed_periods(diag) == (10, 1000)
    assert missed_text(diag) == 'missed 10 of 1,000 periods (1.00 %)'
    assert missed_periods({}) is None and missed_text({}) == ''


def test_strict_rate_judges_the_missed_share() -> None:
    assert strict_rate_error({'missed_pct': 0.1, 'missed_deadlines': 3}, 0.001) is None
    why = strict_rate_error({'missed_pct': 0.5, 'missed_deadlines': 15}, 0.001)
    assert why is not None and '0.500 % of sample periods were missed (15 periods)' in why
    assert 'no missed-period figure' in (strict_rate_error({'missed_pct': None}, 0.5) or '')


def test_bench_constants_are_there_for_every_layout() -> None:
    assert set(STEPS_PER_HOP) == set(LAYOUTS) == set(REALTIME_SHARE)


# -- runs ---------------------------------------------------------------------------------
@pytest.mark.ros
def test_sides_lockstep_equals_offline(tmp_path: Path, domain_id: int) -> None:
    rig = load_rig(None, 'paper', {'common': {'duration_s': 1.0, 't_from_s': 0.5,
                                              'timing': 'lockstep'}})
    bag = tmp_path / 'sides'
    res = run_graph(rig, layout='sides', domain_id=domain_id, record_dir=bag, quiet=True)
    assert res.ok, res.error
    assert res.layout == 'sides' and not res.single_process
    # two processes: each side's nodes share one pid
    pids = res.node_pids
    assert pids['human_force'] == pids['master_sim'] == pids['slave_sim'] != pids['ndob']
    assert pids['ndob'] == pids['ttc']
    assert set(res.cpu_pct) == {'robot_side', 'controller_side', 'runner'}
    off = simulate_discrete(loop_setup(rig))
    with BagReader(bag) as r:
        for topic, want in (('master/joint_states', off.q_m), ('slave/joint_states', off.q)):
            got = r.joint_states(topic).position
            assert got.shape == want.shape
            assert float(np.max(np.abs(got - want))) <= 1e-9, topic
        rec = r.run_record()
    assert rec is not None and rec['layout'] == 'sides'


@pytest.mark.ros
def test_realtime_run_reports_its_calibration_and_missed_periods(tmp_path: Path,
                                                                 domain_id: int) -> None:
    bag = tmp_path / 'rt'
    p = subprocess.run(
        [sys.executable, '-m', 'teleop_ndob_ros.cli', 'run', '--timing', 'realtime',
         '--layout', 'sides', '--rate', '100', '--duration', '2', '--t-from', '1',
         '--domain-id', str(domain_id), '--record', str(bag), '--strict-rate', '1',
         '--json'], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res['layout'] == 'sides' and res['strict_rate'] == 1.0
    cal = res['calibration']
    assert cal['layout'] == 'sides' and cal['rate_hz'] == 100.0
    assert cal['hop_us'] > 0 and cal['roundtrips'] > 0
    assert res['realtime']['missed_pct'] is not None
    # cpu_affinity auto, the default: each side on a CPU of its own, as the kernel has
    # every thread of each process once the graph was up
    cpus = sorted(os.sched_getaffinity(0))
    placed = ({'robot_side': cpus[:1], 'controller_side': cpus[1:2],
               'runner': cpus[2:] or cpus[1:2]} if len(cpus) >= 2 else {})
    assert res['cpu_affinity'] == placed
    assert res['realtime'].get('cpu_affinity', {}) == placed
    with BagReader(bag) as r:
        rec = r.run_record()
        n_state = len(r.joint_states(topics.SLAVE_STATE.name).t_ns)
    assert rec is not None
    if placed:
        assert rec['cpu_affinity'] == '; '.join(
            f'{k}: {",".join(map(str, v))}' for k, v in placed.items())
    assert float(rec['calibration_hop_us']) == pytest.approx(cal['hop_us'], abs=1e-3)
    # the slave's own count of its periods (ticks + skipped) covers at least what it sent
    assert int(rec['periods']) >= n_state - 1 and int(rec['missed_periods']) >= 0
