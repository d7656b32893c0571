"""RecorderNode: every published message lands in the bag, on the right timeline."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from _bag_helpers import chunk_order_errors  # noqa: E402
from conftest import wait_for  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from teleop_ndob_ros import topics  # noqa: E402
from teleop_ndob_ros.bag import BagError, BagExistsError, BagReader  # noqa: E402
from teleop_ndob_ros.bag.info import bag_clock  # noqa: E402
from teleop_ndob_ros.nodes.qos import pub_qos  # noqa: E402
from teleop_ndob_ros.nodes.recorder import (  # noqa: E402
    RecordedTopic,
    RecorderConfig,
    RecorderNode,
    create_recorder,
    graph_topics,
)

pytestmark = pytest.mark.ros
_NS = 1_000_000_000


def spin(executor: Any) -> Any:
    return lambda s: executor.spin_once(timeout_sec=s)


def joint_state(stamp_ns: int, k: int) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, _NS)
    m.name = ['shoulder', 'elbow']
    m.position = [0.001 * k, -0.002 * k]
    m.velocity = [1.0, float(k)]
    m.effort = [0.5, -0.5]
    return m


def close(executor: Any, node: Node) -> None:
    executor.remove_node(node)
    node.destroy_node()


class Burst(Node):
    """Publishes ``n`` messages on each topic from a 1 kHz timer."""

    def __init__(self, ctx: Any, n: int) -> None:
        super().__init__('burst', context=ctx)
        self.n = n
        self.k = 0
        self.sent: dict[str, list[Any]] = {}
        self.pubs = {
            topics.HUMAN_FORCE.name: self.create_publisher(
                Float64MultiArray, topics.HUMAN_FORCE.name, pub_qos(topics.HUMAN_FORCE)),
            topics.MASTER_STATE.name: self.create_publisher(
                JointState, topics.MASTER_STATE.name, pub_qos(topics.MASTER_STATE)),
            topics.SLAVE_COMMAND.name: self.create_publisher(
                Float64MultiArray, topics.SLAVE_COMMAND.name, pub_qos(topics.SLAVE_COMMAND)),
        }
        self.timer: Any = None

    def start(self) -> None:
        self.timer = self.create_timer(0.001, self._on_timer)

    def _on_timer(self) -> None:
        if self.k >= self.n:
            self.timer.cancel()
            return
        k = self.k
        msgs = {
            topics.HUMAN_FORCE.name: Float64MultiArray(data=[0.5 * k, -0.25 * k]),
            topics.MASTER_STATE.name: joint_state(10 * _NS + k * 1_000_000, k),
            topics.SLAVE_COMMAND.name: Float64MultiArray(data=[float(k), 2.0, 3.0]),
        }
        for name, m in msgs.items():
            self.pubs[name].publish(m)
            self.sent.setdefault(name, []).append(m)
        self.k += 1


def test_records_every_message_of_a_1khz_burst(ros_context: Any, executor: Any,
                                               tmp_path: Path) -> None:
    n = 400
    bag = tmp_path / 'burst'
    rec = create_recorder(
        RecorderConfig(out_dir=str(bag), topics=graph_topics(
            ['human/force', 'master/joint_states', 'slave/effort_controller/commands'])),
        executor=executor, context=ros_context,
        run_record={'command': 'test burst', 'n': n})
    assert rec.clock_mode == 'ros'
    burst = Burst(ros_context, n)
    executor.add_node(burst)
    wait_for(lambda: all(p.get_subscription_count() >= 1 for p in burst.pubs.values()), 10.0,
             what='recorder subscriptions matched', spin=spin(executor))
    burst.start()

    def all_recorded() -> bool:
        c = rec.counters()
        return len(c) == 3 and all(v.recorded == n for v in c.values())

    wait_for(all_recorded, 20.0, what=f'{n} messages per topic recorded', spin=spin(executor))
    counts = rec.counters()
    for name, c in counts.items():
        assert (c.received, c.recorded, c.published, c.lost) == (n, n, n, 0), name
    close(executor, rec)

    with BagReader(bag) as r:
        assert not r.incomplete, r.problems
        assert bag_clock(r) == 'ros'
        assert r.run_record() == {'command': 'test burst', 'n': str(n)}
        for short, sent in burst.sent.items():
            name = '/' + short
            info = r.topics[name]
            assert info.message_count == n
            assert info.type_hash.startswith('RIHS01_')
            got = list(r.messages([name]))
            # Every message, in publish order (bytes differ only in CDR padding, which
            # rclpy's serialize_message leaves uninitialised).
            for m, ref in zip(got, sent, strict=True):
                assert len(m.data) == len(serialize_message(ref))
                dec = r.deserialize(m)
                if isinstance(ref, JointState):
                    assert list(dec.position) == list(ref.position)
                    assert list(dec.velocity) == list(ref.velocity)
                    assert list(dec.name) == list(ref.name)
                    assert dec.header.stamp.sec == ref.header.stamp.sec
                else:
                    assert list(dec.data) == list(ref.data)
            log = [m.log_time_ns for m in got]
            assert log == sorted(log)
            # ROS wall clock: sent (DDS source time) before received.
            assert all(0 <= m.log_time_ns - m.publish_time_ns < 5 * _NS for m in got)
        t, names, q, _qd, _tau = r.joint_states('master/joint_states')
        assert (t == [m.log_time_ns for m in r.messages(['master/joint_states'])]).all()
        assert names == ('shoulder', 'elbow')
        assert q[-1, 0] == pytest.approx(0.001 * (n - 1))
        assert 100 < r.topics['/master/joint_states'].rate_hz < 5000  # ~1 kHz timer


def test_lockstep_timeline_is_sim_time(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    bag = tmp_path / 'sim'
    rec = RecorderNode(RecorderConfig(out_dir=str(bag), clock='sim', topics=graph_topics(
        ['/clock', 'master/joint_states', 'human/force'])), context=ros_context)
    executor.add_node(rec)
    player = Node('player', context=ros_context)
    executor.add_node(player)
    pc = player.create_publisher(Clock, '/clock', pub_qos(topics.CLOCK))
    pj = player.create_publisher(JointState, 'master/joint_states',
                                 pub_qos(topics.MASTER_STATE))
    pf = player.create_publisher(Float64MultiArray, 'human/force', pub_qos(topics.HUMAN_FORCE))
    wait_for(lambda: min(p.get_subscription_count() for p in (pc, pj, pf)) >= 1, 10.0,
             what='recorder subscriptions matched', spin=spin(executor))
    steps = 20
    for k in range(steps):
        sim_ns = 5 * _NS + k * 1_000_000
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(sim_ns, _NS)
        pc.publish(c)
        wait_for(lambda s=sim_ns: rec.sim_now_ns == s, 10.0, what=f'/clock {k} received',
                 spin=spin(executor))
        # The state of sample k carries the stamp of sample k - 1 here, to tell them apart.
        pj.publish(joint_state(sim_ns - 1_000_000, k))
        pf.publish(Float64MultiArray(data=[float(k)]))
        wait_for(lambda kk=k: all(v.recorded >= kk + 1 for v in rec.counters().values()),
                 10.0, what=f'step {k} recorded', spin=spin(executor))
    close(executor, rec)

    with BagReader(bag) as r:
        assert bag_clock(r) == 'sim'
        clock = list(r.messages(['/clock']))
        js = list(r.messages(['master/joint_states']))
        fa = list(r.messages(['human/force']))
    assert len(clock) == len(js) == len(fa) == steps
    for k in range(steps):
        sim_ns = 5 * _NS + k * 1_000_000
        assert clock[k].log_time_ns == clock[k].publish_time_ns == sim_ns
        # Issue 10: a stamped message is logged at its own stamp (here sample k - 1's), an
        # unstamped one at the sample it was published in; publish time = log time.
        assert js[k].log_time_ns == js[k].publish_time_ns == sim_ns - 1_000_000
        assert fa[k].log_time_ns == fa[k].publish_time_ns == sim_ns
    assert chunk_order_errors(bag) == []


def test_all_topics_discovers_types_and_qos(ros_context: Any, executor: Any,
                                            tmp_path: Path) -> None:
    bag = tmp_path / 'all'
    rec = RecorderNode(RecorderConfig(out_dir=str(bag), all_topics=True,
                                      discovery_period_s=0.05), context=ros_context)
    executor.add_node(rec)
    player = Node('player', context=ros_context)
    executor.add_node(player)
    qos = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = player.create_publisher(String, 'extra/notes', qos)
    wait_for(lambda: pub.get_subscription_count() >= 1, 10.0,
             what='recorder discovered extra/notes', spin=spin(executor))
    for k in range(30):
        pub.publish(String(data=f'note {k}'))
    wait_for(lambda: rec.counters().get('/extra/notes', None) is not None and
             rec.counters()['/extra/notes'].recorded == 30, 10.0,
             what='30 notes recorded', spin=spin(executor))
    assert '/rosout' not in rec.counters()
    close(executor, rec)
    with BagReader(bag) as r:
        info = r.topics['/extra/notes']
        assert info.type_name == 'std_msgs/msg/String'
        # What the graph reports of the publisher, as ros2 bag record stores it: DDS does
        # not propagate history and depth, so they read unknown / 0.
        assert info.offered_qos_profiles.startswith(
            '- history: unknown\n  depth: 0\n  reliability: best_effort\n'
            '  durability: volatile\n')
        assert [r.deserialize(m).data for m in r.messages(['/extra/notes'])] == [
            f'note {k}' for k in range(30)]


def test_bag_problems_fail_before_spinning(ros_context: Any, tmp_path: Path) -> None:
    (tmp_path / 'exists').mkdir()
    with pytest.raises(BagExistsError, match='already exists'):
        RecorderNode(RecorderConfig(out_dir=str(tmp_path / 'exists')), context=ros_context)
    with pytest.raises(BagError, match='not installed'):
        RecorderNode(RecorderConfig(out_dir=str(tmp_path / 'b'), topics=(
            RecordedTopic('x', 'std_msgs/msg/NoSuchType'),)), context=ros_context)
    with pytest.raises(ValueError, match="clock must be 'auto', 'sim' or 'ros'"):
        RecorderConfig(out_dir='x', clock='gps')


def test_console_script_closes_the_bag_on_sigint(tmp_path: Path, domain_id: int) -> None:
    bag = tmp_path / 'cli'
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}
    cmd = [sys.executable, '-m', 'teleop_ndob_ros.nodes.recorder', '--out', str(bag)]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: (bag / 'cli_0.mcap').exists() or proc.poll() is not None, 30.0,
                 what='the recorder to create its bag')
        assert proc.poll() is None
        # Ready once it logged its start line (subscriptions exist, spinning next).
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert 'recording' in line, line
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        assert rc == 0, (rc, proc.stderr.read()[-3000:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with BagReader(bag) as r:
        assert not r.incomplete, r.problems
        assert set(r.topics) == {'/' + t.name.lstrip('/') for t in (
            *topics.GRAPH_TOPICS, *topics.RECORDED_EXTRA)}
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2
    assert again.stderr.count('\n') == 1 and 'already exists' in again.stderr


def test_lockstep_graph_bag_has_the_offline_bags_log_times(tmp_path: Path,
                                                           domain_id: int) -> None:
    # Issue 10: a lockstep bag logs every message at its sample's stamp, so its log times
    # are those `simulate --record` writes (log = publish = stamp); before, receive order
    # put some a period late, repeated commands' times, and broke chunk order.
    from teleop_ndob_ros.analysis.record import record_result
    from teleop_ndob_ros.config import load_rig
    from teleop_ndob_ros.core.simulation import simulate_discrete
    from teleop_ndob_ros.graph.runner import run_graph
    from teleop_ndob_ros.scenario import loop_setup

    rig = load_rig(None, 'paper', {'common': {'duration_s': 0.3, 't_from_s': 0.1,
                                              'timing': 'lockstep'}})
    res = run_graph(rig, single_process=True, domain_id=domain_id,
                    record_dir=tmp_path / 'graph', quiet=True)
    assert res.ok, res.error
    record_result(simulate_discrete(loop_setup(rig)), rig, tmp_path / 'offline',
                  scenario='paper')

    def times(bag: Path) -> dict[str, list[tuple[int, int]]]:
        with BagReader(bag) as r:
            out: dict[str, list[tuple[int, int]]] = {}
            for m in r.messages([t.name for t in topics.GRAPH_TOPICS
                                 if t is not topics.DIAGNOSTICS]):
                out.setdefault(m.topic, []).append((m.log_time_ns, m.publish_time_ns))
            return out

    graph, offline = times(tmp_path / 'graph'), times(tmp_path / 'offline')
    assert sorted(graph) == sorted(offline)
    for topic, want in offline.items():
        assert graph[topic] == want, topic
    assert chunk_order_errors(tmp_path / 'graph') == []
