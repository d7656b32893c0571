"""Fault injection: every bad-input kind is dropped, counted and never reaches the core;
the watchdog, stale-state stop, gap re-initialisation and divergence stop."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from _ros_helpers import Player, Recorder, make_node, rig_for, spinner, wait_matched
from conftest import wait_for
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from teleop_ndob_ros import topics
from teleop_ndob_ros.core.ndob import NonlinearDisturbanceObserver
from teleop_ndob_ros.nodes.human_force import HumanForceNode
from teleop_ndob_ros.nodes.master_sim import MasterSimNode
from teleop_ndob_ros.nodes.ndob import NdobNode
from teleop_ndob_ros.nodes.qos import sub_qos
from teleop_ndob_ros.nodes.slave_sim import SlaveSimNode
from teleop_ndob_ros.nodes.ttc import TtcNode
from teleop_ndob_ros.scenario import arm, matrix

pytestmark = pytest.mark.ros

EST = '/ndob/disturbance_estimate'
NAN = math.nan


def _bench(node_class, ros_context, executor, tmp_path, rig, *, feeds, record,
           **overrides):
    """One node under test, a Player publishing ``feeds`` (+ /clock) and a Recorder of the
    ``record`` topics, all matched."""
    node = make_node(node_class, ros_context, rig, tmp_path, executor, **overrides)
    player = Player(ros_context)
    rec = Recorder(ros_context, record)
    executor.add_node(player)
    executor.add_node(rec)
    player.pub(feeds)
    player.pub(topics.CLOCK)
    player.pub(topics.RIG_START)
    wait_matched(executor, [node, player, rec])
    return node, player, rec


def _ndob_bench(ros_context, executor, tmp_path, rig=None, **overrides):
    rig = rig or rig_for('paper', common={'duration_s': 1.0})
    node, player, rec = _bench(NdobNode, ros_context, executor, tmp_path, rig,
                               feeds=topics.SLAVE_STATE, record=[EST], **overrides)
    return rig, node, player, rec


S0 = (np.array([0.1, 1.4]), np.array([0.2, -0.3]), np.array([1.0, 2.0]))
S1 = (np.array([0.1002, 1.3997]), np.array([0.21, -0.31]), np.array([1.5, 2.5]))
J = ['joint1', 'joint2']
BAD_STATES = {
    'nan_position': (J, [NAN, 1.4], S0[1], S0[2], 0, 'non_finite'),
    'inf_velocity': (J, S0[0], [0.2, math.inf], S0[2], 0, 'non_finite'),
    'nan_effort': (J, S0[0], S0[1], [NAN, 2.0], 0, 'non_finite'),
    'long_position': (J, [0.1, 1.4, 0.0], S0[1], S0[2], 0, 'wrong_length'),
    'short_effort': (J, S0[0], S0[1], [1.0], 0, 'wrong_length'),
    'unknown_joint': (['joint1', 'jointX'], *S0, 0, 'unknown_joint'),
    'missing_joint': (['joint1'], [0.1], [0.2], [1.0], 0, 'missing_joint'),
    'duplicate_joint': (['joint1', 'joint1'], *S0, 0, 'duplicate_joint'),
    'stamp_repeat': (J, *S1, -1, 'stamp_repeat'),  # the stamp of sample 0 again
    'stamp_backwards': (J, *S1, -2, 'stamp_backwards'),
    'stamp_future': (J, *S1, 10_000, 'stamp_future'),  # 10 s ahead of /clock
}


@pytest.mark.parametrize('kind', sorted(BAD_STATES))
def test_ndob_drops_and_counts_each_bad_slave_state(ros_context, executor, tmp_path, kind):
    rig, node, player, rec = _ndob_bench(ros_context, executor, tmp_path)
    names, pos, vel, eff, dk, reason = BAD_STATES[kind]
    start, period = node.start_ns, node.period_ns
    player.clock(start)
    player.joint_state(topics.SLAVE_STATE, start, J, *S0)
    wait_for(lambda: len(rec.rec[EST]) == 1, 5.0, what='estimate 0', spin=spinner(executor))
    bad_stamp = start + period if dk == 0 else (
        start if dk == -1 else start - period if dk == -2 else start + dk * period)
    player.joint_state(topics.SLAVE_STATE, bad_stamp, names, pos, vel, eff)
    key = f'rejected.slave/joint_states.{reason}'
    wait_for(lambda: node.rejected.get(key) == 1, 5.0, what=key, spin=spinner(executor))
    player.joint_state(topics.SLAVE_STATE, start + period, J, *S1)
    wait_for(lambda: len(rec.rec[EST]) == 2, 5.0, what='estimate 1', spin=spinner(executor))
    assert sum(node.rejected.values()) == 1
    obs = NonlinearDisturbanceObserver(arm(rig.ndob.nominal), matrix(rig.ndob.L))
    obs.reset(S0[0], S0[1])
    assert np.array_equal(rec.series(EST, 2)[1], obs.update(*S1, period / 1e9))
    assert node.fatal_error is None


@pytest.mark.parametrize('data,reason', [([NAN, 1.0], 'non_finite'),
                                         ([1.0, math.inf], 'non_finite'),
                                         ([1.0, 2.0, 3.0], 'wrong_length'),
                                         ([1.0], 'wrong_length')])
def test_slave_sim_ignores_bad_commands(ros_context, executor, tmp_path, data, reason):
    rig = rig_for('paper', common={'duration_s': 1.0})
    node, player, rec = _bench(SlaveSimNode, ros_context, executor, tmp_path, rig,
                               feeds=topics.SLAVE_COMMAND, record=['/slave/joint_states'])
    player.clock(node.start_ns)
    wait_for(lambda: len(rec.rec['/slave/joint_states']) == 1, 5.0, what='state 0',
             spin=spinner(executor))
    x0 = node.arm.x.copy()
    player.array(topics.SLAVE_COMMAND, data)
    key = f'rejected.slave/effort_controller/commands.{reason}'
    wait_for(lambda: node.rejected.get(key) == 1, 5.0, what=key, spin=spinner(executor))
    assert np.array_equal(node.arm.x, x0) and node.k == 0  # the plant never saw it
    player.array(topics.SLAVE_COMMAND, [5000.0, -3.0])  # saturated at 1000 N m
    wait_for(lambda: len(rec.rec['/slave/joint_states']) == 2, 5.0, what='state 1',
             spin=spinner(executor))
    assert not np.array_equal(node.arm.x, x0)
    assert np.array_equal(rec.series('/slave/joint_states', 2)[1], [1000.0, -3.0])


def test_master_sim_and_human_force_drop_bad_inputs(ros_context, executor, tmp_path):
    rig = rig_for('paper', common={'duration_s': 1.0})
    master = make_node(MasterSimNode, ros_context, rig, tmp_path, executor)
    human = make_node(HumanForceNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context)
    rec = Recorder(ros_context, ['/master/joint_states'])
    executor.add_node(player)
    executor.add_node(rec)
    player.pub(topics.HUMAN_FORCE)
    player.pub(topics.CLOCK)
    wait_matched(executor, [master, human, player, rec])
    # One at a time: the control subscription keeps only the newest message (depth 1).
    for i, bad in enumerate(([NAN, 0.0], [0.0, 0.0, 1.0])):
        player.array(topics.HUMAN_FORCE, bad)
        wait_for(lambda i=i: sum(master.rejected.values()) == i + 1, 5.0,
                 what=f'rejection {i}', spin=spinner(executor))
    assert master.rejected == {'rejected.human/force.non_finite': 1,
                               'rejected.human/force.wrong_length': 1}
    assert master.k is None and not rec.rec['/master/joint_states']
    # /clock repeated or off the sample grid: human_force does not publish twice.
    player.clock(human.start_ns)
    wait_for(lambda: human.published == 1, 5.0, what='force 0', spin=spinner(executor))
    for i, stamp in enumerate((human.start_ns, human.start_ns + human.period_ns // 2)):
        player.clock(stamp)
        wait_for(lambda i=i: sum(human.rejected.values()) == i + 1, 5.0,
                 what=f'clock rejection {i}', spin=spinner(executor))
    assert human.rejected == {'rejected./clock.stamp_repeat': 1, 'rejected./clock.off_grid': 1}
    assert human.published == 1


def test_ndob_restarts_after_a_gap_without_a_jump(ros_context, executor, tmp_path):
    rig, node, player, rec = _ndob_bench(ros_context, executor, tmp_path)
    start, period = node.start_ns, node.period_ns
    q, qd = np.array([0.0, 1.5]), np.array([0.5, -0.5])
    player.clock(start)
    for k in range(5):
        player.joint_state(topics.SLAVE_STATE, start + k * period, J, q + 0.001 * k * qd, qd,
                           [3.0, 4.0])
        wait_for(lambda k=k: len(rec.rec[EST]) == k + 1, 5.0, what=f'estimate {k}',
                 spin=spinner(executor))
    before = rec.series(EST, 2)[-1]
    assert np.linalg.norm(before) > 1.0
    k_gap = 200  # 0.2 s later > gap_timeout_s = 0.05 s
    player.clock(start + k_gap * period)
    wait_for(lambda: node.clock_k == k_gap, 5.0, what='the clock', spin=spinner(executor))
    player.joint_state(topics.SLAVE_STATE, start + k_gap * period, J, q + 0.3, qd * 2,
                       [3.0, 4.0])
    wait_for(lambda: len(rec.rec[EST]) == 6, 5.0, what='the estimate after the gap',
             spin=spinner(executor))
    assert node.resets == 1
    assert np.array_equal(rec.series(EST, 2)[-1], before)  # continues, no jump
    player.joint_state(topics.SLAVE_STATE, start + (k_gap + 1) * period, J, q + 0.3005,
                       qd * 2, [3.0, 4.0])
    wait_for(lambda: len(rec.rec[EST]) == 7, 5.0, what='the next estimate',
             spin=spinner(executor))
    obs = NonlinearDisturbanceObserver(arm(rig.ndob.nominal), matrix(rig.ndob.L))
    obs.reset(q + 0.3, qd * 2, before)  # what the node must have done at the gap
    expected = obs.update(q + 0.3005, qd * 2, np.array([3.0, 4.0]), period / 1e9)
    assert np.array_equal(rec.series(EST, 2)[-1], expected)


def _realtime_rig(**node_overrides):
    return rig_for('paper', common={'timing': 'realtime', 'rate_hz': 200.0,
                                    'duration_s': 10.0}, **node_overrides)


def test_watchdog_zeroes_torque_and_resumes(ros_context, executor, tmp_path):
    damping = [2.0, 3.0]
    rig = _realtime_rig(slave_sim={'command_timeout_s': 0.05,
                                   'watchdog_damping_Nms_per_rad': damping,
                                   'disturbance.kind': 'constant',
                                   'disturbance.offset': [5.0, 5.0]})
    node, player, rec = _bench(SlaveSimNode, ros_context, executor, tmp_path, rig,
                               feeds=topics.SLAVE_COMMAND, record=['/slave/joint_states'])
    player.start()  # realtime: t = 0 of the profiles
    cmd = [1.0, 2.0]

    def commanding(s):
        player.array(topics.SLAVE_COMMAND, cmd)
        executor.spin_once(timeout_sec=s)

    def applied(eff):
        d = rec.rec['/slave/joint_states']
        return bool(d) and np.array_equal(d[max(d)][2], eff)

    wait_for(lambda: applied(cmd) and not node.watchdog_active, 5.0,
             what='the command applied', spin=commanding)
    t_stop = time.monotonic()
    wait_for(lambda: node.watchdog_active, 5.0, what='the watchdog',
             spin=spinner(executor))
    # not before the timeout (the last command arrived shortly before t_stop)
    assert time.monotonic() - t_stop >= 0.03
    assert node.counters.get('watchdog_trips') == 1
    n_before = len(rec.rec['/slave/joint_states'])
    d = rec.rec['/slave/joint_states']
    period_ns = round(1e9 / rig.common.rate_hz)

    def on_time_pairs():
        # consecutive ticks one period apart: there effort(k) = -damping * qdot(k-1). A late
        # tick (a busy machine) steps its m periods with the brake on the velocity of each
        # sub-step (slave_sim.on_tick), so its effort is not the previous sample's -b qdot.
        stamps = sorted(d)[n_before + 1:]
        return [(a, b) for a, b in itertools.pairwise(stamps)
                if round((b - a) / period_ns) == 1]
    wait_for(lambda: len(on_time_pairs()) >= 5, 10.0, what='watchdog samples one period apart',
             spin=spinner(executor))
    for a, b in on_time_pairs():
        assert np.array_equal(d[b][2], -np.array(damping) * d[a][1]), (a, b)
    wait_for(lambda: applied(cmd) and not node.watchdog_active, 5.0,
             what='commands applied again', spin=commanding)
    assert node.counters.get('watchdog_trips') == 1


def test_ttc_stops_commanding_on_stale_state_and_resumes(ros_context, executor, tmp_path):
    rig = _realtime_rig(ttc={'use_observer': False, 'master_acceleration_source': 'zero',
                             'state_timeout_s': 0.05})
    node = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context)
    cmds = []
    listener = Node('cmd_listener', context=ros_context)
    listener.create_subscription(Float64MultiArray, topics.SLAVE_COMMAND.name,
                                 lambda m: cmds.append(np.array(m.data)),
                                 sub_qos(topics.SLAVE_COMMAND))
    for n in (player, listener):
        executor.add_node(n)
    for t in (topics.RIG_START, topics.MASTER_STATE, topics.SLAVE_STATE):
        player.pub(t)
    wait_matched(executor, [node, player, listener])
    player.start()
    last = {'m': -1, 's': -1}

    def feed(master=True, slave=True):
        # one sample per TTC tick, stamped with the ROS clock as a driver does
        def spin(s):
            k = node.stats.ticks
            now = player.get_clock().now().nanoseconds
            if master and k > last['m']:
                player.joint_state(topics.MASTER_STATE, now, list(
                    rig.common.master_joints), [0.0, 1.5], [0.0, 0.0])
                last['m'] = k
            if slave and k > last['s']:
                player.joint_state(topics.SLAVE_STATE, now, J, [0.0, 1.5], [0.0, 0.0])
                last['s'] = k
            executor.spin_once(timeout_sec=s)
        return spin

    wait_for(lambda: len(cmds) > 5 and node.commanding, 5.0, what='commands',
             spin=feed())
    wait_for(lambda: not node.commanding, 5.0, what='the stale-state stop',
             spin=feed(slave=False))
    assert 'slave/joint_states' in node.stale_reason and 'old' in node.stale_reason
    assert node.counters.get('stale_stops') == 1
    assert node.diagnostic_values()['commanding'] == 'false'
    n = len(cmds)
    wait_for(lambda: node.stats.ticks > last['s'] + 20, 5.0,
             what='more ticks', spin=feed(slave=False))
    assert len(cmds) <= n + 1  # nothing commanded while stale (one may be in flight)
    wait_for(lambda: node.commanding and len(cmds) > n + 5, 5.0, what='commanding again',
             spin=feed())


def test_divergence_stops_ttc_with_a_clear_error(ros_context, executor, tmp_path):
    rig = rig_for('paper', common={'duration_s': 1.0}, ttc={'max_state_norm': 10.0})
    node = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context)
    rec = Recorder(ros_context, diagnostics=True)
    executor.add_node(player)
    executor.add_node(rec)
    player.pub(topics.SLAVE_STATE)
    wait_matched(executor, [node, player, rec])
    player.joint_state(topics.SLAVE_STATE, node.start_ns, J, [0.0, 1.5], [20.0, 0.0])
    wait_for(lambda: node.fatal_future.done(), 5.0, what='the fatal stop',
             spin=spinner(executor))
    assert 'max_state_norm = 10.0' in node.fatal_error
    with pytest.raises(Exception, match='exceeds max_state_norm'):
        node.raise_if_fatal()
    wait_for(lambda: any('fatal' in v for v in rec.diag_values('ttc')), 5.0,
             what='an ERROR diagnostic', spin=spinner(executor))


def _run_module(module, domain_id, *ros_args, timeout=20.0, feed=None, ctx=None):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}
    proc = subprocess.Popen([sys.executable, '-m', module, '--ros-args', *ros_args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        if feed is not None:
            feed(proc)
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out + err


def test_main_exits_1_on_divergence_and_2_on_bad_parameters(ros_context, executor, domain_id):
    code, text = _run_module('teleop_ndob_ros.nodes.ndob', domain_id, '-p',
                             'L:=[0.0, 1.0, 100.0, 10.0]')
    assert code == 2 and 'Hurwitz' in text, text
    code, text = _run_module('teleop_ndob_ros.nodes.ttc', domain_id, '-p', 'rate_hz:=-3.0')
    assert code == 2 and 'rate_hz' in text, text
    player = Player(ros_context)
    executor.add_node(player)
    pub = player.pub(topics.SLAVE_STATE)

    player.pub(topics.CLOCK)

    def feed(proc):
        wait_for(lambda: pub.get_subscription_count() >= 1 or proc.poll() is not None, 15.0,
                 what='the ndob process to subscribe', spin=spinner(executor))
        k = [0]

        def next_sample(s):
            # A sample every poll (depth-1 subscription: some may be overwritten, none
            # needed): a held torque of 500 N m the arm does not follow looks like a huge
            # disturbance, beyond max_estimate_Nm = 1 after one update.
            stamp = 1_000_000_000 + k[0] * 1_000_000
            player.clock(stamp)
            player.joint_state(topics.SLAVE_STATE, stamp, J, [0.0, 1.5], [0.0, 0.0],
                               [500.0, 0.0])
            k[0] += 1
            executor.spin_once(timeout_sec=s)

        wait_for(lambda: proc.poll() is not None, 15.0, what='the ndob process to stop',
                 spin=next_sample)

    code, text = _run_module('teleop_ndob_ros.nodes.ndob', domain_id, '-p',
                             'max_estimate_Nm:=1.0', feed=feed)
    assert code == 1, text
    assert 'max_estimate_Nm = 1.0' in text


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_main_stops_cleanly_on_a_signal_with_a_final_diagnostic(ros_context, executor,
                                                                 domain_id, sig):
    import signal

    rec = Recorder(ros_context, diagnostics=True)
    executor.add_node(rec)

    def feed(proc):
        # realtime: diagnostics at 2 Hz, so one arriving proves the writer has matched us
        wait_for(lambda: rec.diag_values('slave_sim') or proc.poll() is not None, 20.0,
                 what='a diagnostic from the slave_sim process', spin=spinner(executor))
        proc.send_signal(getattr(signal, sig))
        wait_for(lambda: any(v.get('final') == 'true' for v in rec.diag_values('slave_sim')),
                 10.0, what='the final diagnostic', spin=spinner(executor))

    code, text = _run_module('teleop_ndob_ros.nodes.slave_sim', domain_id, '-p',
                             'timing:=realtime', feed=feed)
    assert code == 0, text
    assert rec.diag_values('slave_sim')[-1]['timing'] == 'realtime'
