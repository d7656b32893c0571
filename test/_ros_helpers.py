"""Helpers for the node tests: node factories, graph matching, a lockstep coordinator that
does the runner's job, and a recorder.

Everything runs in the test's one EventsExecutor; waits are conditions with timeouts.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from conftest import wait_for
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from teleop_ndob_ros import topics
from teleop_ndob_ros.config import load_rig, write_params_file
from teleop_ndob_ros.nodes.qos import pub_qos, sub_qos
from teleop_ndob_ros.params import RigParams

_IGNORED_TOPICS = ('/rosout', '/parameter_events', '/diagnostics')
_NS = 1_000_000_000


def rig_for(scenario: str = 'paper', **overrides: dict[str, Any]) -> RigParams:
    """The resolved parameter set of a scenario, with ``{'common'|node: {key: value}}``;
    a shortened run gets ``t_from_s`` at half its duration unless given."""
    common = overrides.get('common')
    if common and 'duration_s' in common and 't_from_s' not in common:
        overrides = {**overrides, 'common': {**common, 't_from_s': common['duration_s'] / 2}}
    return load_rig(None, scenario, overrides or None)


def make_node(cls: type, ctx: Any, rig: RigParams, tmp_path: Path, executor: Any,
              **node_overrides: Any) -> Any:
    """Start node ``cls`` with the rig's params file, plus ``parameter_overrides``."""
    from rclpy.parameter import Parameter

    f = tmp_path / 'p.yaml'
    if not f.exists():
        write_params_file(rig, f)
    overrides = [Parameter(k, value=v) for k, v in node_overrides.items()]
    node = cls(context=ctx, cli_args=['--ros-args', '--params-file', str(f)],
               parameter_overrides=overrides)
    executor.add_node(node)
    return node


def spinner(executor: Any) -> Callable[[float], None]:
    return lambda s: executor.spin_once(timeout_sec=s)


def wait_matched(executor: Any, nodes: Iterable[Node], timeout_s: float = 10.0) -> None:
    """Wait until every publisher of ``nodes`` is matched with every subscription to its
    topic among ``nodes`` (discovery done: no lockstep message can be lost)."""
    nodes = list(nodes)
    subs: dict[str, int] = {}
    for n in nodes:
        for s in n.subscriptions:
            subs[s.topic_name] = subs.get(s.topic_name, 0) + 1
    pubs = [p for n in nodes for p in n.publishers
            if p.topic_name not in _IGNORED_TOPICS and subs.get(p.topic_name)]

    def matched() -> bool:
        return all(p.get_subscription_count() >= subs[p.topic_name] for p in pubs)

    wait_for(matched, timeout_s, what='publishers matched with their subscriptions',
             spin=spinner(executor))


class Coordinator(Node):
    """The runner's lockstep coordinator: publishes ``/clock`` sample k = 0 … N and k+1 only
    after the k-th command arrived. ``on_step(k)`` runs just before ``/clock`` k (a test
    playing another node publishes there)."""

    def __init__(self, ctx: Any, rig: RigParams, *,
                 on_step: Callable[[int], None] | None = None, name: str = 'coordinator'
                 ) -> None:
        super().__init__(name, context=ctx)
        c = rig.common
        self.period_ns = int(round(1e9 / c.rate_hz))
        self.start_ns = int(round(c.start_time_s * 1e9))
        self.N = int(round(c.duration_s * 1e9 / self.period_ns))
        self.on_step = on_step
        self.k = -1
        self.commands: list[np.ndarray] = []
        self.done = False
        self.t_first_ns = 0
        self.t_last_ns = 0
        self._clock = Clock()
        self._pub = self.create_publisher(Clock, topics.CLOCK.name, pub_qos(topics.CLOCK))
        self.create_subscription(Float64MultiArray, topics.SLAVE_COMMAND.name,
                                 self._on_command, sub_qos(topics.SLAVE_COMMAND))

    def publish_clock(self, k: int) -> None:
        if self.on_step is not None:
            self.on_step(k)
        s, ns = divmod(self.start_ns + k * self.period_ns, _NS)
        self._clock.clock.sec = s
        self._clock.clock.nanosec = ns
        self.k = k
        self._pub.publish(self._clock)

    def start(self) -> None:
        self.t_first_ns = time.perf_counter_ns()
        self.publish_clock(0)

    def _on_command(self, msg: Float64MultiArray) -> None:
        self.commands.append(np.array(msg.data))
        if self.k >= self.N:
            self.done = True
            self.t_last_ns = time.perf_counter_ns()
            return
        self.publish_clock(self.k + 1)

    def steps_per_s(self) -> float:
        return (self.N + 1) / ((self.t_last_ns - self.t_first_ns) / 1e9)


class Recorder(Node):
    """Records JointState topics by stamp: ``rec[topic] = {stamp_ns: (pos, vel, eff)}``,
    and every ``diagnostics`` message."""

    def __init__(self, ctx: Any, joint_topics: Iterable[str] = (), *,
                 diagnostics: bool = False, name: str = 'recorder') -> None:
        super().__init__(name, context=ctx)
        self.rec: dict[str, dict[int, tuple[np.ndarray, ...]]] = {}
        self.diag: list[Any] = []
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        for t in joint_topics:
            self.rec[t] = {}
            self.create_subscription(JointState, t, self._cb(t), qos)
        if diagnostics:
            from diagnostic_msgs.msg import DiagnosticArray
            self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name,
                                     self.diag.append, qos)

    def _cb(self, topic: str) -> Callable[[JointState], None]:
        store = self.rec[topic]

        def cb(msg: JointState) -> None:
            st = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
            store[st] = (np.array(msg.position), np.array(msg.velocity), np.array(msg.effort),
                         list(msg.name))
        return cb

    def series(self, topic: str, field: int) -> np.ndarray:
        d = self.rec[topic]
        return np.array([d[k][field] for k in sorted(d)])

    def diag_values(self, node_name: str) -> list[dict[str, str]]:
        out = []
        for arr in self.diag:
            for st in arr.status:
                if st.name == node_name:
                    out.append({kv.key: kv.value for kv in st.values})
        return out


class Player(Node):
    """Publishes on any graph topic with the graph's QoS (the test playing a node)."""

    def __init__(self, ctx: Any, name: str = 'player') -> None:
        super().__init__(name, context=ctx)
        self.pubs: dict[str, Any] = {}

    def pub(self, topic: topics.Topic) -> Any:
        if topic.name not in self.pubs:
            mt = {topics.JOINT_STATE: JointState,
                  topics.FLOAT64_ARRAY: Float64MultiArray,
                  topics.CLOCK_TYPE: Clock,
                  topics.RIG_START.type_name: Time}[topic.type_name]
            self.pubs[topic.name] = self.create_publisher(mt, topic.name, pub_qos(topic))
        return self.pubs[topic.name]

    def joint_state(self, topic: topics.Topic, stamp_ns: int, names: list[str],
                    position: Any = (), velocity: Any = (), effort: Any = ()) -> None:
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), _NS)
        m.name = list(names)
        m.position = [float(x) for x in position]
        m.velocity = [float(x) for x in velocity]
        m.effort = [float(x) for x in effort]
        self.pub(topic).publish(m)

    def array(self, topic: topics.Topic, values: Any) -> None:
        m = Float64MultiArray()
        m.data = [float(x) for x in values]
        self.pub(topic).publish(m)

    def start(self, stamp_ns: int | None = None) -> int:
        """Realtime: publish the latched ``rig/start_time`` (default: now, by this node's
        ROS clock); returns it (ns)."""
        if stamp_ns is None:
            stamp_ns = self.get_clock().now().nanoseconds
        m = Time()
        m.sec, m.nanosec = divmod(int(stamp_ns), _NS)
        self.pub(topics.RIG_START).publish(m)
        return int(stamp_ns)

    def clock(self, stamp_ns: int) -> None:
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(int(stamp_ns), _NS)
        self.pub(topics.CLOCK).publish(m)
