"""``replay``: recorded bytes republished in order with the recorded timing, ros2 bag play flags,
and the lockstep master replay (sample k on /clock k)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import wait_for
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from teleop_ndob_ros.analysis.record import record_result
from teleop_ndob_ros.bag import BagReader, BagWriter
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.nodes.master_replay import LockstepReplayNode, make_master_replay
from teleop_ndob_ros.nodes.playback import ReplayError, ReplayOptions
from teleop_ndob_ros.nodes.replay import ReplayNode
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros
TS = get_typestore(Stores.ROS2_JAZZY)
JS, FA, CLOCK = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray', \
    'rosgraph_msgs/msg/Clock'
T0 = 3 * 10**9
TOL_S = 0.03  # arrival-time tolerance against the bag's timing


def _cdr(msg: Any) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


def _js(ns: int, k: int) -> bytes:
    t = TS.types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
    h = TS.types['std_msgs/msg/Header'](stamp=t, frame_id='')
    return _cdr(TS.types[JS](header=h, name=['a', 'b'], position=np.array([k, -k], float),
                             velocity=np.zeros(2), effort=np.zeros(0)))


def _fa(k: int) -> bytes:
    lay = TS.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    return _cdr(TS.types[FA](layout=lay, data=np.array([k, 0.5 * k])))


def _clock(ns: int) -> bytes:
    t = TS.types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
    return _cdr(TS.types[CLOCK](clock=t))


# Irregular spacing (5..40 ms) so that timing errors show.
GAPS_MS = [10, 25, 5, 40, 15, 30, 10, 20, 35, 5, 25, 15, 10, 30, 20, 5, 40, 10, 15, 25]
LOG_NS = [T0 + 10**6 * int(x) for x in np.concatenate([[0], np.cumsum(GAPS_MS)])]


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """/js (JointState) and /arr (Float64MultiArray) alternating, plus a recorded /clock."""
    path = tmp_path_factory.mktemp('replay') / 'bag'
    with BagWriter(path) as w:
        w.add_topic('/js', JS)
        w.add_topic('/arr', FA)
        w.add_topic('/clock', CLOCK)
        for k, ns in enumerate(LOG_NS):
            if k % 2 == 0:
                w.write('/js', _js(ns, k), ns, ns)
            else:
                w.write('/arr', _fa(k), ns, ns)
            w.write('/clock', _clock(ns), ns, ns)
    return path


class Collector(Node):
    """Raw subscriptions that note (topic, arrival monotonic s, bytes)."""

    def __init__(self, context: Any, topics: dict[str, type]) -> None:
        super().__init__('collector', context=context, start_parameter_services=False)
        self.got: list[tuple[str, float, bytes]] = []
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        for name, cls in topics.items():
            self.create_subscription(cls, name, lambda d, n=name: self.got.append(
                (n, time.monotonic(), d)), qos, raw=True)

    def on(self, topic: str) -> list[tuple[str, float, bytes]]:
        return [g for g in self.got if g[0] == topic]


def _spin(executor: Any) -> Any:
    return lambda s: executor.spin_once(timeout_sec=s)


def _play(executor: Any, ctx: Any, bag: Path, options: ReplayOptions,
          listen: dict[str, type], expect: int, timeout_s: float = 20.0
          ) -> tuple[ReplayNode, Collector, float]:
    """Start paused, wait until every replay publisher with a listener is matched, resume,
    wait for ``expect`` messages and the end. Returns (player, collector, resume time)."""
    col = Collector(ctx, listen)
    executor.add_node(col)
    player = ReplayNode(bag, options=ReplayOptions(**{**options.__dict__,
                                                      'start_paused': True}), context=ctx)
    executor.add_node(player)
    player.start()
    matched = [t for t in listen if t in player.replay_topics or (
        t == '/clock' and options.clock_hz > 0)]
    wait_for(lambda: all(player.subscription_count(t) >= 1 for t in matched), 10.0,
             what='replay publishers matched', spin=_spin(executor))
    wait_for(player.ready.is_set, 20.0, what='player ready', spin=_spin(executor))
    # Paused: nothing but /clock (which, as in ros2 bag play, ticks the paused time).
    assert player.paused and not [g for g in col.got if g[0] != '/clock']
    t_resume = time.monotonic()
    player.resume()
    wait_for(lambda: len([g for g in col.got if g[0] != '/clock']) >= expect
             and player.done.is_set(), timeout_s, what=f'{expect} replayed messages',
             spin=_spin(executor))
    assert player.error is None
    return player, col, t_resume


def _recorded(bag: Path, topics: list[str]) -> list[tuple[str, int, bytes]]:
    with BagReader(bag) as r:
        return [(m.topic, m.log_time_ns, m.data) for m in r.messages(topics)]


def test_every_message_in_order_with_the_recorded_timing(bag: Path, ros_context: Any,
                                                         executor: Any) -> None:
    rec = _recorded(bag, ['/js', '/arr'])
    _, col, _ = _play(executor, ros_context, bag, ReplayOptions(),
                      {'/js': JointState, '/arr': Float64MultiArray}, len(rec))
    got = [g for g in col.got if g[0] in ('/js', '/arr')]
    assert [(t, d) for t, _, d in got] == [(t, d) for t, _, d in rec]  # bytes unchanged
    arrival = np.array([a for _, a, _ in got]) - got[0][1]
    planned = (np.array([ns for _, ns, _ in rec]) - rec[0][1]) / 1e9
    np.testing.assert_allclose(arrival, planned, atol=TOL_S)


def test_rate_2_halves_the_span(bag: Path, ros_context: Any, executor: Any) -> None:
    rec = _recorded(bag, ['/js', '/arr'])
    _, col, _ = _play(executor, ros_context, bag, ReplayOptions(rate=2.0),
                      {'/js': JointState, '/arr': Float64MultiArray}, len(rec))
    span = col.got[-1][1] - col.got[0][1]
    bag_span = (rec[-1][1] - rec[0][1]) / 1e9
    assert span == pytest.approx(bag_span / 2, abs=TOL_S)


def test_start_offset_skips_the_first_seconds(bag: Path, ros_context: Any,
                                              executor: Any) -> None:
    offset = 0.2
    rec = [r for r in _recorded(bag, ['/js', '/arr']) if r[1] >= T0 + offset * 1e9]
    _, col, t_resume = _play(executor, ros_context, bag,
                             ReplayOptions(start_offset_s=offset, exclude_topics=('/clock',)),
                             {'/js': JointState, '/arr': Float64MultiArray}, len(rec))
    assert [d for _, _, d in col.got] == [d for _, _, d in rec]
    # The first message after the offset comes at its time past the offset, not later.
    first_due = (rec[0][1] - T0) / 1e9 - offset
    assert col.got[0][1] - t_resume == pytest.approx(first_due, abs=TOL_S)


def test_topic_filters_and_remap(bag: Path, ros_context: Any, executor: Any) -> None:
    n_js = len(_recorded(bag, ['/js']))
    player, col, _ = _play(
        executor, ros_context, bag,
        ReplayOptions(topics=('js', '/arr'), exclude_topics=('/arr',), remap=('/js:=/moved',)),
        {'/moved': JointState, '/js': JointState, '/arr': Float64MultiArray}, n_js)
    assert player.replay_topics == ['/js']
    assert {t for t, _, _ in col.got} == {'/moved'}
    assert len(col.got) == n_js


def test_clock_publishes_bag_time_instead_of_the_recorded_clock(
        bag: Path, ros_context: Any, executor: Any) -> None:
    rec = _recorded(bag, ['/js', '/arr'])
    player, col, _ = _play(executor, ros_context, bag, ReplayOptions(clock_hz=100.0),
                           {'/clock': Clock, '/js': JointState, '/arr': Float64MultiArray},
                           len(rec))
    assert '/clock' not in player.replay_topics
    from rclpy.serialization import deserialize_message

    clocks = [deserialize_message(d, Clock) for _, _, d in col.on('/clock')]
    ns = np.array([c.clock.sec * 10**9 + c.clock.nanosec for c in clocks])
    assert len(ns) >= 20  # 100 Hz over the ~0.4 s bag
    assert np.all(np.diff(ns) >= 0)
    assert ns[0] >= T0 and ns[-1] <= LOG_NS[-1] + 50_000_000


def test_loop_starts_over(bag: Path, ros_context: Any, executor: Any) -> None:
    rec = _recorded(bag, ['/js'])
    col = Collector(ros_context, {'/js': JointState})
    executor.add_node(col)
    player = ReplayNode(bag, options=ReplayOptions(topics=('/js',), loop=True, rate=4.0,
                                                   start_paused=True), context=ros_context)
    executor.add_node(player)
    player.start()
    wait_for(lambda: player.subscription_count('/js') >= 1, 10.0, what='match',
             spin=_spin(executor))
    player.resume()
    wait_for(lambda: len(col.got) >= 2 * len(rec) + 1, 20.0, what='two passes',
             spin=_spin(executor))
    player.stop()
    datas = [d for _, _, d in col.got]
    assert datas[:len(rec)] == datas[len(rec):2 * len(rec)] == [d for _, _, d in rec]


def test_bad_options_are_clear_errors(bag: Path, ros_context: Any) -> None:
    with pytest.raises(ReplayError, match='--rate 0'):
        ReplayOptions(rate=0)
    with pytest.raises(ReplayError, match='old_topic:=new_topic'):
        ReplayOptions(remap=('nothing',))
    with pytest.raises(ReplayError, match=r'--wait-for-all-acked -2: .*-1 \(do not wait\)'):
        ReplayOptions(wait_for_all_acked_ms=-2)
    with pytest.raises(ReplayError, match=r'--wait-for-subscribers -1\.0: expected a timeout'):
        ReplayOptions(wait_for_subscribers_s=-1.0)
    with pytest.raises(ReplayError, match=r'--delay -0\.5: expected >= 0 s'):
        ReplayOptions(delay_s=-0.5)
    with pytest.raises(ReplayError, match='--topics /nope: no such topic'):
        ReplayNode(bag, options=ReplayOptions(topics=('/nope',)), context=ros_context)


def test_rosbags_written_bag_replays(tmp_path: Path, ros_context: Any, executor: Any) -> None:
    path = tmp_path / 'theirs'
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/slave/joint_states', JS, typestore=TS)
        for k in range(15):
            ns = T0 + k * 20_000_000
            w.write(conn, ns, _js(ns, k))
    rec = _recorded(path, ['/slave/joint_states'])
    _, col, _ = _play(executor, ros_context, path, ReplayOptions(),
                      {'/slave/joint_states': JointState}, len(rec))
    assert [d for _, _, d in col.got] == [d for _, _, d in rec]


@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rig = load_rig(None, 'paper', {'common': {'duration_s': 0.02, 't_from_s': 0.0}})
    res = simulate_discrete(loop_setup(rig))
    return record_result(res, rig, tmp_path_factory.mktemp('sim') / 'bag', scenario='paper')


def test_lockstep_master_replay_sends_sample_k_on_clock_k(sim_bag: Path, ros_context: Any,
                                                          executor: Any) -> None:
    from rclpy.serialization import serialize_message

    node = make_master_replay(sim_bag, timing='lockstep', context=ros_context)
    assert isinstance(node, LockstepReplayNode)
    executor.add_node(node)
    col = Collector(ros_context, {'master/joint_states': JointState,
                                  'master/joint_accelerations': Float64MultiArray})
    executor.add_node(col)
    clock_pub = col.create_publisher(Clock, '/clock', 10)
    wait_for(lambda: clock_pub.get_subscription_count() >= 1
             and node.subscription_count('master/joint_states') >= 1
             and node.subscription_count('master/joint_accelerations') >= 1, 10.0,
             what='lockstep replay matched', spin=_spin(executor))
    with BagReader(sim_bag) as r:
        states = [m.data for m in r.messages(['/master/joint_states'])]
        accels = [m.data for m in r.messages(['/master/joint_accelerations'])]
        stamps = r.joint_states('master/joint_states').stamp_ns.tolist()
    for k in (0, 1, 2, 7, 20):  # any order: the node looks the sample up by stamp
        before = len(col.got)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(stamps[k], 10**9)
        clock_pub.publish(serialize_message(msg))
        wait_for(lambda b=before: len(col.got) >= b + 2, 10.0, what=f'sample {k}',
                 spin=_spin(executor))
        (t_a, _, d_a), (t_s, _, d_s) = col.got[before:before + 2]
        assert (t_a, d_a) == ('master/joint_accelerations', accels[k])
        assert (t_s, d_s) == ('master/joint_states', states[k])
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamps[-1] + 500_000, 10**9)  # off the grid
    clock_pub.publish(serialize_message(msg))
    wait_for(lambda: node.missing == 1, 10.0, what='missing sample counted',
             spin=_spin(executor))
    assert node.published == 5 and node.done.is_set()


def test_realtime_master_replay_has_only_master_topics(sim_bag: Path, ros_context: Any) -> None:
    node = make_master_replay(sim_bag, timing='realtime', context=ros_context)
    try:
        assert isinstance(node, ReplayNode)
        assert sorted(node.replay_topics) == ['/master/joint_accelerations',
                                              '/master/joint_states']
    finally:
        node.destroy_node()


def test_cli_start_paused_resumes_on_sigusr1(bag: Path, domain_id: int, ros_context: Any,
                                             executor: Any) -> None:
    rec = _recorded(bag, ['/js'])
    col = Collector(ros_context, {'/js': JointState})
    executor.add_node(col)
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'teleop_ndob_ros.graph.replay', str(bag), '--topics', '/js',
         '--start-paused', '--domain-id', str(domain_id)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
        text=True)
    try:
        wait_for(lambda: col.count_publishers('/js') >= 1, 20.0, what='replay process up',
                 spin=_spin(executor))
        # Discovery is two-way: give the player's writer time to see our reader.
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert not col.got  # still paused
        proc.send_signal(signal.SIGUSR1)
        wait_for(lambda: len(col.got) >= len(rec), 20.0, what='replayed messages',
                 spin=_spin(executor))
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert 'SIGUSR1' in err and f'published {len(rec)} messages' in err
    assert [d for _, _, d in col.got] == [d for _, _, d in rec]


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    for argv in ([str(tmp_path / 'missing')], [str(tmp_path), '--rate', '0']):
        p = subprocess.run([sys.executable, '-m', 'teleop_ndob_ros.graph.replay', *argv],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and p.stderr.count('\n') == 1, p.stderr
        assert 'Traceback' not in p.stderr


def test_a_fast_clock_does_not_starve_playback(bag: Path, domain_id: int, ros_context: Any,
                                               executor: Any) -> None:
    """``replay --clock 1e5`` (issue 16): the clock ticks are interleaved with the messages in
    the player thread and skipped when late, so the messages keep their recorded timing."""
    rec = _recorded(bag, ['/js', '/arr'])
    col = Collector(ros_context, {'/js': JointState, '/arr': Float64MultiArray})
    executor.add_node(col)
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'teleop_ndob_ros.graph.replay', str(bag), '--clock', '1e5',
         '--wait-for-subscribers', '60', '--domain-id', str(domain_id)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
        text=True)
    try:  # spin meanwhile: arrival times are taken in the callbacks
        wait_for(lambda: len(col.got) >= len(rec) and proc.poll() is not None, 120.0,
                 what='replayed messages and the end of replay', spin=_spin(executor))
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    for topic in ('/js', '/arr'):  # two writers: in order per topic
        assert [d for _, _, d in col.on(topic)] == [d for t, _, d in rec if t == topic]
    when = {d: a for _, a, d in col.got}
    arrival = np.array([when[d] for _, _, d in rec])
    planned = (np.array([ns for _, ns, _ in rec]) - rec[0][1]) / 1e9
    np.testing.assert_allclose(arrival - arrival[0], planned, atol=TOL_S)
    assert 'skipped as late (the player was busy)' in err


def test_fast_heartbeat_profile_is_named_only_while_open_and_never_over_a_users(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    from teleop_ndob_ros.graph.replay import PROFILES_ENV, fast_heartbeat_profile

    monkeypatch.delenv(PROFILES_ENV, raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    with fast_heartbeat_profile() as path:
        assert path is not None and os.environ[PROFILES_ENV] == path
        ns = {'d': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
        hb = ET.parse(path).getroot().find('.//d:data_writer/d:times/d:heartbeatPeriod', ns)
        assert hb is not None
        period_s = int(hb.findtext('d:sec', '', ns)) + int(hb.findtext('d:nanosec', '', ns)) / 1e9
        assert period_s == 0.01
    assert PROFILES_ENV not in os.environ and not Path(path).exists()
    mine = tmp_path / 'mine.xml'
    for env in (PROFILES_ENV, 'FASTDDS_DEFAULT_PROFILES_FILE'):
        monkeypatch.setenv(env, str(mine))
        with fast_heartbeat_profile() as path:
            assert path is None and os.environ[env] == str(mine)
        assert os.environ[env] == str(mine)
        monkeypatch.delenv(env)
