"""``simulate --record`` writes the graph's bag; ``metrics BAG`` equals ``simulate --json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from teleop_ndob_ros import cli, topics
from teleop_ndob_ros.analysis.metrics import (
    BAG_KEYS,
    AnalysisError,
    bag_metrics,
    rig_from_params_yaml,
)
from teleop_ndob_ros.analysis.record import (
    params_yaml_text,
    record_result,
    sample_messages,
    sample_stamp_ns,
)
from teleop_ndob_ros.bag import BagReader, BagReadError, BagWriter
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.plant import joint_torque_from_tip_force
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.scenario import arm, loop_setup, result_metrics

TS = get_typestore(Stores.ROS2_JAZZY)
RUN = ['--scenario', 'paper_short', '--duration', '3', '--t-from', '1']


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope='module')
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Path]:
    """A 3 s paper run, its result and its bag."""
    rig = load_rig(None, 'paper_short', {'common': {'duration_s': 3.0, 't_from_s': 1.0}})
    res = simulate_discrete(loop_setup(rig))
    bag = record_result(res, rig, tmp_path_factory.mktemp('rec') / 'run', scenario='paper_short',
                        argv=['teleop-ndob', 'simulate'])
    return rig, res, bag


@pytest.mark.parametrize('extra', [[], ['--no-ndob'], ['--delay-steps', '2']])
def test_metrics_of_recorded_bag_equal_simulate_json(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str]) -> None:
    bag = tmp_path / 'bag'
    rc, out, _ = run_cli(['simulate', *RUN, *extra, '--json', '--record', str(bag)], capsys)
    assert rc == 0
    sim = json.loads(out)
    rc, out, err = run_cli(['metrics', str(bag), '--json'], capsys)
    assert rc == 0, err
    got = json.loads(out)
    assert 'notes' not in got, got.get('notes')
    for key, value in sim.items():
        assert got[key] == value, key  # exact: the same floats, not approximately
    assert set(got) == set(sim) | set(BAG_KEYS)
    assert len(got['segments']) == 1 and got['alignment']['slave_used_share'] == 1.0


def test_t_from_flag_equals_simulate_t_from(short_run: tuple[Any, Any, Path]) -> None:
    rig, res, bag = short_run
    want = result_metrics(rig, res, scenario='paper_short', t_from_s=2.5)
    got = bag_metrics(bag, t_from_s=2.5)
    assert {k: got[k] for k in want} == want
    assert got['samples'] == 501


def test_bag_holds_the_graph_topics_stamps_and_values(short_run: tuple[Any, Any, Path]) -> None:
    rig, res, bag = short_run
    n = len(res.t)
    stamps = sample_stamp_ns(rig, np.arange(n))
    assert stamps[0] == 1_000_000_000 and stamps[1] - stamps[0] == 1_000_000
    with BagReader(bag) as r:
        assert not r.incomplete, r.problems
        recorded = (*topics.GRAPH_TOPICS, topics.FEEDBACK_ESTIMATE)  # as the ndob publishes
        assert {t: r.topics[t].type_name for t in r.topics} == {
            '/' + t.name.lstrip('/'): t.type_name for t in recorded}
        for t in recorded:
            if t is not topics.DIAGNOSTICS:
                assert r.topics['/' + t.name.lstrip('/')].message_count == n
        m = r.joint_states('master/joint_states')
        assert m.names == rig.common.master_joints
        np.testing.assert_array_equal(m.stamp_ns, stamps)
        np.testing.assert_array_equal(m.t_ns, stamps)
        np.testing.assert_array_equal(m.publish_time_ns, stamps)
        np.testing.assert_array_equal(m.position, res.q_m)
        np.testing.assert_array_equal(m.velocity, res.qd_m)
        np.testing.assert_array_equal(
            m.effort, joint_torque_from_tip_force(arm(rig.master_sim.arm), res.q_m, res.force))
        s = r.joint_states('slave/joint_states')
        assert s.names == rig.common.joints
        np.testing.assert_array_equal(s.position, res.q)
        np.testing.assert_array_equal(s.effort[0], [0.0, 0.0])
        np.testing.assert_array_equal(s.effort[1:], res.tau_applied[:-1])
        d = r.joint_states('slave/disturbance')
        assert d.position.shape == (n, 0)
        np.testing.assert_array_equal(d.effort, res.d)
        np.testing.assert_array_equal(r.joint_states('ndob/disturbance_estimate').effort,
                                      res.d_hat)
        np.testing.assert_array_equal(r.float64_arrays('slave/effort_controller/commands').data,
                                      res.tau)
        np.testing.assert_array_equal(r.float64_arrays('master/joint_accelerations').data,
                                      res.qdd_m)
        np.testing.assert_array_equal(r.float64_arrays('human/force').data, res.force)
        clocks = [r.deserialize(msg).clock for msg in r.messages(['/clock'])]
        assert [c.sec * 10**9 + c.nanosec for c in clocks] == stamps.tolist()
        # In each sample the accelerations come before the master state (as master_sim sends).
        order = [msg.topic for msg in r.messages() if msg.log_time_ns == stamps[5]]
        assert order.index('/master/joint_accelerations') < order.index('/master/joint_states')
        rec = r.run_record()
    assert rec is not None
    assert rec['scenario'] == 'paper_short' and rec['timing'] == 'offline'
    assert rec['command_line'] == 'teleop-ndob simulate'
    assert rig_from_params_yaml(rec['params_yaml'], source='test') == rig


def test_fast_serialization_equals_rosbags_message_by_message(
        short_run: tuple[Any, Any, Path]) -> None:
    rig, res, _ = short_run
    fast = sample_messages(res, rig)
    slow = sample_messages(res, rig, fast=False)
    assert [t for t, _ in fast] == [t for t, _ in slow]
    for (topic, a), (_, b) in zip(fast, slow):
        assert len(a) == len(b) == len(res.t)
        assert a == b, topic.name


def test_params_yaml_round_trips_a_non_default_rig() -> None:
    rig = load_rig(None, 'model_mismatch', {'common': {'rate_hz': 500.0}, 'ttc': {
        'use_observer': False}})
    assert rig_from_params_yaml(params_yaml_text(rig), source='x') == rig


def _foreign_bag(path: Path, names: list[str], *, n: int = 400, swap: bool = False,
                 t0_ns: int = 5 * 10**9) -> None:
    """JointState topics written by rosbags' own Writer (rosbag2 v9, MCAP), no run record;
    the master's joints are ``master_<name>``."""
    t = TS.types['builtin_interfaces/msg/Time']
    h = TS.types['std_msgs/msg/Header']
    js = TS.types['sensor_msgs/msg/JointState']
    empty = np.zeros(0)

    def msg(ns: int, pos: Any, eff: Any, prefix: str = '') -> bytes:
        order = [1, 0] if swap else [0, 1]
        p = empty if pos is None else np.asarray(pos, dtype=float)[order]
        e = empty if eff is None else np.asarray(eff, dtype=float)[order]
        return bytes(TS.serialize_cdr(js(
            header=h(stamp=t(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=''),
            name=[prefix + names[i] for i in order], position=p, velocity=empty, effort=e),
            'sensor_msgs/msg/JointState'))

    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {name: w.add_connection('/' + name, 'sensor_msgs/msg/JointState', typestore=TS)
                 for name in ('master/joint_states', 'slave/joint_states',
                              'slave/disturbance', 'ndob/disturbance_estimate')}
        for k in range(n):
            ns = t0_ns + k * 2_000_000  # 500 Hz
            tk = k * 0.002
            qm = [np.sin(tk), np.cos(tk)]
            q = [np.sin(tk) + 0.01, np.cos(tk) - 0.02]
            d = [1.0, 2.0 + tk]
            dh = [1.0 - 0.1, 2.0 + tk + 0.2]
            for name, data in (('master/joint_states', msg(ns, qm, None, 'master_')),
                               ('slave/joint_states', msg(ns, q, None)),
                               ('slave/disturbance', msg(ns, None, d)),
                               ('ndob/disturbance_estimate', msg(ns, None, dh))):
                w.write(conns[name], ns + 7, data)


def test_foreign_rosbags_bag_goes_through_metrics(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'theirs'
    _foreign_bag(bag, ['joint1', 'joint2'])
    m = bag_metrics(bag)
    assert m['scenario'] == 'unknown'
    assert m['rate_hz'] == pytest.approx(500.0)
    assert any('package defaults' in note for note in m['notes'])
    assert any('inferred from the slave stamps' in note for note in m['notes'])
    np.testing.assert_allclose(m['tracking_max_rad'], [0.01, 0.02], rtol=1e-9)
    np.testing.assert_allclose(m['estimation_max'], [0.1, 0.2], rtol=1e-9)
    rc, out, err = run_cli(['metrics', str(bag)], capsys)
    assert rc == 0 and 'note: no run record' in err and 'tracking RMS' in out
    # Joints listed in the other order are matched by name.
    swapped = tmp_path / 'swapped'
    _foreign_bag(swapped, ['joint1', 'joint2'], swap=True)
    assert bag_metrics(swapped)['tracking_max_rad'] == m['tracking_max_rad']
    # Other joint names: taken in message order, with a note.
    other = tmp_path / 'other'
    _foreign_bag(other, ['shoulder', 'elbow'])
    mo = bag_metrics(other)
    assert mo['tracking_max_rad'] == m['tracking_max_rad']
    assert any('taken in message order' in note for note in mo['notes'])
    # A real robot's bag: wall-clock stamps.
    wall = tmp_path / 'wall'
    _foreign_bag(wall, ['joint1', 'joint2'], t0_ns=1_765_000_000_123_456_789)
    mw = bag_metrics(wall)
    assert mw['tracking_max_rad'] == m['tracking_max_rad'] and mw['samples'] == m['samples']


def test_truncated_bag_is_a_one_line_error(tmp_path: Path, short_run: tuple[Any, Any, Path],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    _, _, bag = short_run
    src = next(bag.glob('*.mcap'))
    data = src.read_bytes()
    for name, keep in (('half', len(data) // 2), ('head', 100), ('tiny', 5)):
        cut = tmp_path / name
        cut.mkdir()
        (cut / src.name).write_bytes(data[:keep])
        rc, out, err = run_cli(['metrics', str(cut), '--json'], capsys)
        assert rc == 2 and out == ''
        assert err.count('\n') == 1 and err.startswith('teleop-ndob metrics: error: '), err
        assert 'Traceback' not in err
    rc, _, err = run_cli(['metrics', str(tmp_path / 'half')], capsys)
    assert 'incomplete bag' in err and 'reindex' in err
    rc, out, err = run_cli(['metrics', str(tmp_path / 'half'), '--allow-incomplete', '--json'],
                           capsys)
    assert rc == 0, err
    m = json.loads(out)
    assert 0 < m['samples'] < 2001 and any('incomplete' in n for n in m['notes'])


def test_missing_topic_and_foreign_files_are_clear_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'partial'
    with BagWriter(bag) as w:
        w.add_topic('/slave/joint_states', 'sensor_msgs/msg/JointState')
    with pytest.raises(AnalysisError, match='no topic master/joint_states; metrics need'):
        bag_metrics(bag)
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'notabag' / 'x.mcap').write_bytes(b'hello, this is not mcap at all' * 10)
    with pytest.raises(BagReadError):
        bag_metrics(tmp_path / 'notabag')
    for path in (bag, tmp_path / 'notabag', tmp_path / 'missing'):
        rc, out, err = run_cli(['metrics', str(path)], capsys)
        assert rc == 2 and out == '' and err.count('\n') == 1, err


def test_metrics_table_says_whether_inside_bounds(short_run: tuple[Any, Any, Path],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    _, _, bag = short_run
    rc, out, _ = run_cli(['metrics', str(bag)], capsys)
    assert rc == 0
    assert 'bound (19)' in out and out.rstrip().splitlines()[-1].startswith(
        'run stayed inside the bounds')


@pytest.mark.slow
def test_metrics_of_a_60s_bag(tmp_path: Path) -> None:
    """A 60 s, 1 kHz bag (the graph's 9 topics) is analysed whole. How long that takes is a
    benchmark figure (`teleop-ndob bench`: metrics_60s_bag_s), not a pass/fail here."""
    rig = load_rig()
    n = int(round(rig.common.duration_s * rig.common.rate_hz)) + 1
    t = np.arange(n) / rig.common.rate_hz
    res = simulate_discrete(loop_setup(load_rig(None, 'paper', {'common': {
        'duration_s': 0.01, 't_from_s': 0.0}})))
    res.t = t
    for name in ('q_m', 'qd_m', 'qdd_m', 'q', 'qd', 'tau', 'tau_applied', 'd', 'd_hat'):
        setattr(res, name, np.column_stack([np.sin(t), np.cos(t)]))
    res.force = np.column_stack([np.cos(t), np.sin(t)])
    bag = record_result(res, rig, tmp_path / 'long', scenario='paper')
    m = bag_metrics(bag)
    assert m['samples'] == 50001  # every sample after t_from = 10 s of 60 s, aligned
    assert m['tracking_rms_rad'] == [0.0, 0.0]  # q and q_m were written equal


def test_bag_without_the_true_disturbance_has_unknown_estimation_metrics(
        tmp_path: Path, short_run: tuple[Any, Any, Path]) -> None:
    """A real slave records no `slave/disturbance`: tracking metrics are unchanged and the
    estimation metrics are None, not an error (`run --slave external`)."""
    _, _, full = short_run
    from test_analysis_real_slave import without_disturbance

    cut = without_disturbance(full, tmp_path / 'no_disturbance', keep_topic=False)
    want, got = bag_metrics(full), bag_metrics(cut)
    for key in ('tracking_rms_rad', 'tracking_max_rad', 'tracking_norm_max_rad',
                'bound_tracking_rad', 'samples'):
        assert got[key] == want[key], key
    for key in ('estimation_rms', 'estimation_max', 'estimation_norm_max'):
        assert got[key] is None, key
    assert got['within_bounds']['estimation'] is None
    assert any('slave/disturbance' in n for n in got['notes'])
