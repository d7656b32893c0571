"""Is the graph up? What a run needs on the graph (:func:`requirements`), what is still
missing (:class:`GraphCheck`), another rig on the domain (:func:`other_rig`), the nodes'
own reports (:class:`DiagnosticsTap`), and when a restarted node is recorded again
(:class:`RejoinWatch`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .. import topics
from ..core.grid import NS_PER_S
from ..nodes.coordinator import CoordinatorNode
from ..params import RigParams

#: default wait for the graph to come up (s): a cold multi-process start on a loaded
#: 2-core host takes a few seconds of imports plus discovery.
GRAPH_TIMEOUT_S = 30.0
#: the graph must stay complete this long before stepping (s); see :func:`_wait_graph`.
GRAPH_SETTLE_S = 1.0
#: an explicit --domain-id: look this long for another rig before starting (s).
PROBE_S = 2.5


ANY_DRIVER = ''  # a requirement any node outside the rig can meet (the external driver)
_UNCHECKED_TOPICS = ('/rosout', '/parameter_events')


def requirements(rig: RigParams, *, slave: str, master: str, nodes: Sequence[str]
                 ) -> list[tuple[str, str, str]]:
    """Every ``(node, 'pub'|'sub', topic)`` the running graph must show."""
    t = topics
    req: list[tuple[str, str, str]] = []

    def add(node: str, kind: str, *tps: topics.Topic) -> None:
        req.extend((node, kind, x.name) for x in tps)

    if 'human_force' in nodes:
        add('human_force', 'pub', t.HUMAN_FORCE)
    if 'master_sim' in nodes:
        add('master_sim', 'sub', t.HUMAN_FORCE)
        add('master_sim', 'pub', t.MASTER_ACCEL, t.MASTER_STATE)
    if rig.master_sim.feedback.enabled and 'master_sim' in nodes:  # docs/bilateral.md
        add('human_force', 'sub', t.MASTER_STATE)
        add('human_force', 'pub', t.HUMAN_FELT)
        add('master_sim', 'sub', t.FEEDBACK_ESTIMATE, t.SLAVE_STATE, t.HUMAN_FELT)
        add('master_sim', 'pub', *(x for x in t.BILATERAL_TOPICS if x is not t.HUMAN_FELT))
    if master != 'sim':
        add('master_replay', 'pub', t.MASTER_ACCEL, t.MASTER_STATE)
    if 'slave_sim' in nodes:
        add('slave_sim', 'sub', t.SLAVE_COMMAND)
        add('slave_sim', 'pub', t.SLAVE_STATE, t.DISTURBANCE)
    if slave == 'external' and rig.common.timing == 'lockstep':
        # lockstep: the driver is a step of the chain and must follow /clock like slave_sim;
        # realtime goes without it: a driver may start late (docs/real-slave.md)
        add(ANY_DRIVER, 'pub', t.SLAVE_STATE)
        add(ANY_DRIVER, 'sub', t.SLAVE_COMMAND)
        add(ANY_DRIVER, 'sub', t.CLOCK)
    add('ndob', 'sub', t.SLAVE_STATE)
    add('ndob', 'pub', t.DISTURBANCE_ESTIMATE)
    if 'link' in nodes:  # the master side's samples reach the ttc across the link
        add('link', 'sub', t.MASTER_STATE, t.MASTER_ACCEL)
        add('link', 'pub', t.LINK_MASTER_ACCEL, t.LINK_MASTER_STATE)
        add('ttc', 'sub', t.LINK_MASTER_STATE, t.LINK_MASTER_ACCEL, t.SLAVE_STATE)
        if rig.common.timing == 'lockstep':
            add('link', 'pub', t.LINK_DELIVERED)
            add('ttc', 'sub', t.LINK_DELIVERED)
    else:
        add('ttc', 'sub', t.MASTER_STATE, t.SLAVE_STATE)
    if rig.ttc.master_acceleration_source == 'topic' and 'link' not in nodes:
        add('ttc', 'sub', t.MASTER_ACCEL)
    if rig.ttc.use_observer:
        add('ttc', 'sub', t.DISTURBANCE_ESTIMATE)
    add('ttc', 'pub', t.SLAVE_COMMAND)
    for n in nodes:  # every rig node takes /clock (lockstep) or the start time (realtime)
        add(n, 'sub', t.CLOCK if rig.common.timing == 'lockstep' else t.RIG_START)
    return req


class GraphCheck:
    """Is the graph complete? :meth:`missing` lists what is not (yet) there."""

    def __init__(self, coord: CoordinatorNode, recorder: Any,
                 reqs: Sequence[tuple[str, str, str]], local_nodes: Sequence[Any]) -> None:
        self.coord = coord
        self.recorder = recorder
        self.reqs = [(n, k, coord.resolve_topic_name(tp)) for n, k, tp in reqs]
        self.own = {n.get_name() for n in local_nodes}
        # Publishers in this process: their matches can be read, so every one must be
        # matched with every subscription on the graph (the writer side decides delivery).
        self.local_pubs = [p for n in local_nodes for p in n.publishers
                           if p.topic_name not in _UNCHECKED_TOPICS]
        #: nodes in other processes whose publishers' matches must be reported
        #: (``matched.<topic>`` in their diagnostics), and the reports (node -> values)
        self.remote: list[str] = []
        self.reports: Mapping[str, Mapping[str, str]] = {}

    def _names(self, kind: str, topic: str) -> list[str]:
        infos = (self.coord.get_publishers_info_by_topic(topic) if kind == 'pub'
                 else self.coord.get_subscriptions_info_by_topic(topic))
        return [i.node_name for i in infos]

    def missing(self) -> list[str]:
        out = []
        cache: dict[tuple[str, str], list[str]] = {}
        for node, kind, topic in self.reqs:
            names = cache.setdefault((kind, topic), self._names(kind, topic))
            if node == ANY_DRIVER:
                if not [n for n in names if n not in self.own]:
                    verb = 'publishes' if kind == 'pub' else 'subscribes'
                    out.append(f'no external slave driver {verb} {topic}')
            elif node not in names:
                out.append(f'{node} has not {"advertised" if kind == "pub" else "subscribed"} '
                           f'{topic}')
        clock = self.coord.clock_publisher.topic_name  # /clock, or realtime's start time
        want = len(self._names('sub', clock))
        got = self.coord.clock_publisher.get_subscription_count()
        if got < want:
            out.append(f"the coordinator's {clock} publisher is matched with {got} of {want} "
                       'subscriptions')
        for sub, tp in ((self.coord.command_sub, topics.SLAVE_COMMAND),
                        (self.coord.estimate_sub, topics.DISTURBANCE_ESTIMATE)):
            if sub is None:
                continue
            name = self.coord.resolve_topic_name(tp.name)
            want = len(self._names('pub', name))
            got = sub.get_publisher_count()
            if want == 0 or got < want:
                out.append(f"the coordinator's {name} subscription is matched with {got} of "
                           f'{want} publishers')
        for p in self.local_pubs:
            want = len(self._names('sub', p.topic_name))
            got = p.get_subscription_count()
            if got < want:
                out.append(f'a {p.topic_name} publisher in this process is matched with {got} '
                           f'of {want} subscriptions')
        # Publishers in the nodes' processes: their own report of their matches (lockstep
        # nodes report before stepping, realtime ones from the start).
        for name in self.remote:
            vals = self.reports.get(name)
            if vals is None:
                out.append(f'{name} has not reported its matched endpoints yet')
                continue
            for key, value in vals.items():
                if not key.startswith('matched.'):
                    continue
                topic = self.coord.resolve_topic_name(key[len('matched.'):])
                want = len(self._names('sub', topic))
                got = int(value) if value.isdigit() else 0
                if got < want:
                    out.append(f"{name}'s {topic} publisher is matched with {got} of {want} "
                               'subscriptions')
        for e in getattr(self.recorder, '_entries', ()):  # TODO(bag): a public API
            handle = getattr(e, 'handle', None)
            if handle is None or e.name in _UNCHECKED_TOPICS:
                continue
            want = len(self._names('pub', e.name))
            got = handle.get_publisher_count()
            if got < want:
                out.append(f"the recorder's {e.name} subscription is matched with {got} of "
                           f'{want} publishers')
        return out


def other_rig(node: Any, expected: Mapping[str, int]) -> str | None:
    """Another rig on this domain, as one phrase naming it, or None.

    A rig is another ``/clock`` publisher, or more nodes named ``coordinator``, ``recorder``
    or after one of this run's rig nodes than ``expected`` (name -> how many are this run's
    own so far). A node of another name (an external driver, even one named ``slave_sim``
    when this run has none) is not a rig.

    :param node: any node of this run (for the graph queries).
    """
    names = [n for n, _ns in node.get_node_names_and_namespaces()]
    for name, mine in expected.items():
        n = names.count(name)
        if n > mine:
            return f'another node named {name} (a second rig, {n} on the graph)'
    clock = node.resolve_topic_name(topics.CLOCK.name)
    pubs = [i.node_name for i in node.get_publishers_info_by_topic(clock)]
    ours = expected.get('coordinator', 0)
    if len(pubs) > ours:
        others = sorted(set(pubs) - {'coordinator'}) or ['coordinator']
        shown = [UNNAMED if n == _UNKNOWN_NODE else n for n in others]
        return f'another /clock publisher (node {", ".join(shown)})'
    return None


class RejoinWatch:
    """When is a node whose process exited (``--allow-restart``) back in the recording?

    A node is back once the recorder has, on every topic the node publishes, a message
    published after its exit was noticed: that message can only be from a new process (one
    in flight from the dead one was published before). The recorder discovers the new
    publisher on its own, seconds after the node's other subscribers under load, so "its
    subscribers receive it again" does not mean "it is recorded again".

    :param reqs: the run's requirements (:func:`requirements`, names resolved as
        :class:`GraphCheck` has them): which topics each node publishes.
    """

    def __init__(self, reqs: Sequence[tuple[str, str, str]]) -> None:
        self._pubs: dict[str, list[str]] = {}
        for node, kind, topic in reqs:
            if kind == 'pub' and node != ANY_DRIVER:
                self._pubs.setdefault(node, []).append(topic)
        self._exited: dict[str, int] = {}  # node -> when its exit was noticed (ROS ns)

    def exited(self, node: str, at_ns: int) -> None:
        """``node``'s process was noticed gone at ``at_ns`` (system clock, ns)."""
        if self._pubs.get(node):
            self._exited[node] = at_ns

    def back(self, counters: Mapping[str, Any], now_ns: int
             ) -> list[tuple[str, list[str], float]]:
        """The nodes back since the last call, each with its topics and the time from its
        exit to ``now_ns`` (s). ``counters``: the recorder's (:meth:`counters`)."""
        out = []
        for node, at in list(self._exited.items()):
            tps = self._pubs[node]
            if all(tp in counters and counters[tp].last_publish_ns > at for tp in tps):
                del self._exited[node]
                out.append((node, tps, (now_ns - at) / NS_PER_S))
        return out

    @property
    def waiting(self) -> list[str]:
        """The nodes that exited and are not back yet."""
        return sorted(self._exited)


#: what rmw reports for an endpoint whose participant's node names are not yet discovered
_UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
UNNAMED = 'not yet named'


class DiagnosticsTap:
    """The values of each node's latest ``diagnostics`` status (a recorder tap).

    A node restarted mid-run (``--allow-restart``) counts from 0 again: a count that goes
    down is added to what the node's earlier life counted, so the counts are the run's.
    """

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self._type = DiagnosticArray
        self.latest: dict[str, dict[str, str]] = {}
        self._raw: dict[str, dict[str, int]] = {}
        self._base: dict[str, dict[str, int]] = {}

    def __call__(self, data: bytes, _recv_ns: int) -> None:
        from rclpy.serialization import deserialize_message

        arr = deserialize_message(data, self._type)
        for st in arr.status:
            vals = {kv.key: kv.value for kv in st.values}
            raw = self._raw.setdefault(st.name, {})
            base = self._base.setdefault(st.name, {})
            for key, value in vals.items():
                if not value.isdigit() or key.startswith('matched.'):
                    continue
                n = int(value)
                if n < raw.get(key, 0):  # a new process of the same node
                    base[key] = base.get(key, 0) + raw[key]
                raw[key] = n
                if key in base:
                    vals[key] = str(n + base[key])
            self.latest[st.name] = vals

    def refusal_since(self, node: str, since_ns: int) -> str | None:
        """What ``node`` last refused for its content (nodes/diagnostics.py ``refused.*``,
        published at once in lockstep), if that was at node time ``since_ns`` or later:
        ``'<node> refused its input on <topic> (<reason>): <detail>'``; else None. A
        stranger's messages refused for their tag are never among them, nor the other
        reasons of ``nodes.safety.NON_BLOCKING_REASONS``."""
        vals = self.latest.get(node)
        if not vals or 'refused.sim_time_s' not in vals:
            return None
        try:
            at_ns = round(float(vals['refused.sim_time_s']) * NS_PER_S)
        except ValueError:
            return None
        if at_ns < since_ns:
            return None
        return (f"{node} refused its input on {vals.get('refused.topic', '?')} "
                f"({vals.get('refused.reason', '?')}): {vals.get('refused.detail', '')}")
