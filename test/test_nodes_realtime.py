"""Realtime: every node on the ROS clock, t = 0 from the latched ``rig/start_time``;
external stamps accepted at their own rate, phase and jitter; diagnostics in both modes.

Rates are low (200 Hz) and nothing asserts a rate: the tests wait on what is published."""

from __future__ import annotations

import numpy as np
import pytest
from _ros_helpers import Coordinator, Player, Recorder, make_node, rig_for, spinner, wait_matched
from conftest import wait_for
from test_nodes_lockstep import ALL

from teleop_ndob_ros import topics
from teleop_ndob_ros.core.ndob import NonlinearDisturbanceObserver
from teleop_ndob_ros.nodes.master_sim import MasterSimNode
from teleop_ndob_ros.nodes.ndob import NdobNode
from teleop_ndob_ros.nodes.ttc import TtcNode
from teleop_ndob_ros.scenario import arm, matrix

pytestmark = pytest.mark.ros

TIMING_KEYS = ('ticks', 'period_p99_us', 'jitter_p99_us', 'missed_deadlines')
J = ['joint1', 'joint2']
MJ = ['master_joint1', 'master_joint2']
MS = 1_000_000


def _rt_rig(**overrides):
    return rig_for('paper', common={'timing': 'realtime', 'rate_hz': 200.0,
                                    'duration_s': 10.0}, **overrides)


def _player(ros_context, executor, nodes, *feeds):
    player = Player(ros_context, 'player')
    executor.add_node(player)
    for t in (topics.RIG_START, *feeds):
        player.pub(t)
    wait_matched(executor, [*nodes, player])
    return player


def test_realtime_graph_tracks_on_the_ros_clock(ros_context, executor, tmp_path):
    # No disturbance: the tracking error is then the graph's own (sampling, delay, jitter).
    rig = _rt_rig(slave_sim={'disturbance.kind': 'constant', 'disturbance.offset': [0.0, 0.0]})
    nodes = [make_node(cls, ros_context, rig, tmp_path, executor) for cls in ALL]
    by_name = {n.get_name(): n for n in nodes}
    rec = Recorder(ros_context, ['/slave/joint_states', '/master/joint_states'],
                   diagnostics=True)
    executor.add_node(rec)
    go = _player(ros_context, executor, [*nodes, rec])
    start = go.start()
    wait_for(lambda: len(rec.rec['/slave/joint_states']) >= 150 and
             all(rec.diag_values(n) for n in by_name), 30.0,
             what='150 realtime slave samples and diagnostics from every node',
             spin=spinner(executor))
    now = go.get_clock().now().nanoseconds
    for n in nodes:
        n.raise_if_fatal()
        assert n.start_ros_ns == start
    slave, ttc = by_name['slave_sim'], by_name['ttc']
    assert ttc.commanding and ttc.commands > 100
    assert slave.commands_applied > 100
    m = rec.rec['/master/joint_states']
    s = rec.rec['/slave/joint_states']
    # stamps are the ROS clock: after the start, not after now
    assert start <= min(s) and max(s) <= now and start <= min(m) and max(m) <= now
    ms = np.array(sorted(m))
    err = 0.0
    for st in sorted(s)[-50:]:  # the master sample nearest in time
        near = int(ms[np.argmin(np.abs(ms - st))])
        err = max(err, float(np.linalg.norm(s[st][0] - m[near][0])))
    assert err < 0.02  # the slave follows the master (measured 3e-3 rad on a loaded host)
    for name in by_name:
        last = rec.diag_values(name)[-1]
        for key in TIMING_KEYS:
            assert key in last, (name, sorted(last))
        if name != 'human_force':
            assert 'input_age_p99_us' in last, (name, sorted(last))
    assert 'pair_offset_us' in rec.diag_values('ttc')[-1]


def test_lockstep_diagnostics_every_sim_second_and_at_shutdown(ros_context, executor,
                                                                tmp_path):
    rig = rig_for('paper', common={'duration_s': 1.0})
    nodes = [make_node(cls, ros_context, rig, tmp_path, executor) for cls in ALL]
    coord = Coordinator(ros_context, rig)
    rec = Recorder(ros_context, diagnostics=True)
    executor.add_node(coord)
    executor.add_node(rec)
    wait_matched(executor, [*nodes, coord, rec])
    coord.start()
    wait_for(lambda: coord.done and all(rec.diag_values(n.get_name()) for n in nodes), 30.0,
             what='the run and a diagnostic at t = 1 s from every node',
             spin=spinner(executor))
    for n in nodes:
        (v,) = rec.diag_values(n.get_name())
        assert v['timing'] == 'lockstep' and v['sim_time_s'] == '2.000000'
        assert int(v['ticks']) >= 1000 and 'period_p99_us' in v
    ttc = nodes[-1]
    executor.remove_node(ttc)
    ttc.destroy_node()
    wait_for(lambda: len(rec.diag_values('ttc')) == 2, 5.0, what='the final diagnostic',
             spin=spinner(executor))
    assert rec.diag_values('ttc')[-1]['commands'] == str(coord.N + 1)


def test_a_node_started_mid_run_gets_the_latched_start(ros_context, executor, tmp_path):
    rig = _rt_rig()
    go = Player(ros_context, 'go')
    executor.add_node(go)
    start = go.start(go.get_clock().now().nanoseconds - 3_000 * MS)  # 3 s into the run
    ttc = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    wait_for(lambda: ttc.stats.ticks > 5, 10.0, what='ticks after the latched start',
             spin=spinner(executor))
    assert ttc.start_ros_ns == start
    assert ttc.t_at(ttc.tick_ns) >= 3.0
    # a different start later (another run on the domain) is not believed
    go.start(start + 500 * MS)
    wait_for(lambda: ttc.rejected.get('rejected.rig/start_time.restart') == 1, 5.0,
             what='the second start rejected', spin=spinner(executor))
    assert ttc.start_ros_ns == start


def test_ndob_takes_an_external_stream_as_it_comes(ros_context, executor, tmp_path):
    # Its own rate (about 100 Hz against the rig's 200), its own phase, jitter, joint order
    # reversed, stamps from the ROS clock, a late start: every sample is used with its true
    # h, and the estimates equal the core observer's (expm) on the same samples.
    rig = _rt_rig()
    node = make_node(NdobNode, ros_context, rig, tmp_path, executor)
    rec = Recorder(ros_context, ['/ndob/disturbance_estimate'])
    executor.add_node(rec)
    player = _player(ros_context, executor, [node, rec], topics.SLAVE_STATE)
    player.start(player.get_clock().now().nanoseconds - 3_000 * MS)
    rng = np.random.default_rng(1)
    now = player.get_clock().now().nanoseconds - 200 * MS  # a past the receiver accepts
    samples = []
    for i in range(12):
        now += int((10 + rng.uniform(-3, 3)) * MS) + 137  # jitter, off any grid
        q = np.array([0.1 + 0.01 * i, 1.4 - 0.005 * i])
        qd = np.array([0.2, -0.3]) + 0.01 * i
        eff = np.array([1.0 + i, 2.0 - i])
        samples.append((now, q, qd, eff))
        player.joint_state(topics.SLAVE_STATE, now, J[::-1], q[::-1], qd[::-1], eff[::-1])
        wait_for(lambda i=i: len(rec.rec['/ndob/disturbance_estimate']) == i + 1, 5.0,
                 what=f'estimate {i}', spin=spinner(executor))
    # a stamp beyond the tolerance ahead of the receiver's clock is dropped and counted
    future = player.get_clock().now().nanoseconds + 1_000 * MS
    player.joint_state(topics.SLAVE_STATE, future, J, q, qd, eff)
    wait_for(lambda: node.rejected.get('rejected.slave/joint_states.stamp_future') == 1, 5.0,
             what='the future stamp rejected', spin=spinner(executor))
    obs = NonlinearDisturbanceObserver(arm(rig.ndob.nominal), matrix(rig.ndob.L))
    got = rec.rec['/ndob/disturbance_estimate']
    prev = None
    for stamp, q, qd, eff in samples:
        want = (obs.reset(q, qd) if prev is None else
                obs.update(q, qd, eff, (stamp - prev) / 1e9))
        prev = stamp
        np.testing.assert_allclose(got[stamp][2], want, rtol=1e-9, atol=1e-9)
    assert node.resets == 0 and sum(node.rejected.values()) == 1


def test_ttc_pairs_the_newest_slave_sample_with_the_nearest_master(ros_context, executor,
                                                                   tmp_path):
    rig = _rt_rig(ttc={'use_observer': False, 'master_acceleration_source': 'zero'})
    node = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    player = _player(ros_context, executor, [node], topics.MASTER_STATE, topics.SLAVE_STATE)
    player.start()
    base = player.get_clock().now().nanoseconds - 50 * MS
    for j in range(5):  # master at 200 Hz: base, base + 5 ms, ... (one at a time: depth 1)
        player.joint_state(topics.MASTER_STATE, base + 5 * j * MS, MJ, [0.0, 1.5], [0.0, 0.0])
        wait_for(lambda j=j: node.master is not None and
                 node.master.stamp == base + 5 * j * MS, 5.0, what=f'master sample {j}',
                 spin=spinner(executor))
    s_stamp = base + 12 * MS  # nearest: base + 10 ms (2 ms before), not base + 15 ms
    player.joint_state(topics.SLAVE_STATE, s_stamp, J, [0.0, 1.5], [0.0, 0.0])
    wait_for(lambda: node.commands == 1, 5.0, what='the command', spin=spinner(executor))
    assert node.pair == (s_stamp, base + 10 * MS)
    assert node.diagnostic_values()['pair_offset_us'] == '-2000.0'


def test_master_starts_where_the_slave_is_and_homes_at_bounded_speed(ros_context, executor,
                                                                     tmp_path):
    home, speed = [0.1, 1.2], 0.6
    rig = _rt_rig(master_sim={'start_from_slave': True, 'home': True, 'home_q_rad': home,
                              'home_speed_rad_s': speed})
    node = make_node(MasterSimNode, ros_context, rig, tmp_path, executor)
    rec = Recorder(ros_context, ['/master/joint_states'])
    executor.add_node(rec)
    player = _player(ros_context, executor, [node, rec], topics.SLAVE_STATE)
    player.start()
    wait_for(lambda: node.stats.ticks > 10, 5.0, what='ticks', spin=spinner(executor))
    assert node.phase == 'waiting' and not rec.rec['/master/joint_states']
    q0 = [-0.2, 1.5]
    player.joint_state(topics.SLAVE_STATE, player.get_clock().now().nanoseconds, J[::-1],
                       q0[::-1], [0.3, 0.0])
    wait_for(lambda: node.phase == 'teleop', 10.0, what='the move home',
             spin=spinner(executor))
    m = rec.rec['/master/joint_states']
    wait_for(lambda: len(m) > 0, 5.0, what='master samples', spin=spinner(executor))
    first, last = m[min(m)], m[max(m)]
    np.testing.assert_allclose(first[0], q0, atol=1e-12)  # where the slave was
    qd = np.array([m[k][1] for k in sorted(m)])
    assert np.abs(qd).max() <= speed * (1 + 1e-9)
    np.testing.assert_allclose(last[0], home, atol=1e-3)
