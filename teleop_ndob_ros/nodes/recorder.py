"""Recorder node: raw (serialized) subscriptions written straight into a rosbag2 MCAP bag.

The timeline (docs/bags.md, "The clock of the timeline"): in lockstep (``use_sim_time`` true, or
``clock='sim'``) every message is logged at the stamp of the sample it belongs to, and
``publish_time = log_time``: a stamped message of the rig's topics (``header.stamp``, or the
``Clock`` value) at its own stamp; any other (unstamped, or like ``/parameter_events`` not
stamped on the sample grid) at the sim time it was *published* in, the value of the last
``/clock`` whose DDS source time precedes the message's own source time (every node is on
this host, so the source times share one clock; receive times would put a message late
whenever ``/clock`` overtakes it in the recorder). So the bag's log times are the
sample grid, without the receive-order jitter. In realtime both are the ROS wall clock:
``log_time`` the receive time and ``publish_time`` the DDS source (send) time.

How messages are taken. rclpy 7.1.6's ``EventsExecutor`` cannot take raw subscriptions
(``SystemError: null argument to internal routine`` on the first message) and the
``SingleThreadedExecutor`` loses messages already at 20k msg/s (measured:
53168 of 60000). So the node takes its messages itself: its subscriptions are rcl
subscriptions owned by the node but not registered with rclpy's executors, waited on by a
wait set in a dedicated thread that only appends ``(topic, bytes, times)`` to a queue; a
second thread writes the queue into the bag. The node itself (its discovery timer,
parameters) spins in whatever executor the caller uses, the ``EventsExecutor`` in
:func:`main`.

Longer than 400 lines because the two threads, the discovery of late topics and the sim-time
mapping share one node's state (entries, clock history, queue); the bag itself is
:class:`~teleop_ndob_ros.bag.BagWriter`.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import importlib
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .. import __version__
from ..bag import BagError, BagWriter, QosProfileSpec
from ..bag.codec import leading_stamp_ns
from ..bag.msgdefs import has_leading_stamp, normalize_type_name
from ..bag.writer import CLOCK_KEY, RECORDER_RECORD_NAME
from ..topics import BY_NAME, CLOCK_TYPE, GRAPH_TOPICS, RECORDED_EXTRA, Topic
from .stop_signals import handler_options, stop_signals

_INFINITE_NS = 2**63 - 1
_CLOCK_TOPIC = '/clock'
#: after a wake that took messages, the take thread sleeps this long (s) so that the next
#: wake takes a batch: each wake rebuilds the wait set of every subscription (Fast DDS
#: attaches and detaches each one, ~300 us of CPU a wake) and takes the GIL from the nodes.
#: Realtime took 10 ms first (10x fewer wakes at 1 kHz); lockstep took 1 ms (in ``single`` a
#: step's 9 messages had woken it up to 9 times: 30 % fewer steps/s), and then still woke
#: about once a step; at 10 ms, once every 6-15 steps: the runner's CPU per step 530-684 ->
#: 497-542 us in ``per-node``, 762-955 -> 746-797 us in ``single`` (3 alternated pairs of
#: 8 s lockstep runs each). Timestamps come from the middleware, so the delay changes no log
#: time and no figure; the queues (``queue_depth`` 1000) hold 100x more than a topic sends
#: in that time at 1 kHz, and a lockstep step waits while the recorder is more than
#: ``MAX_LAG_STEPS`` (400) steps behind.
TAKE_COALESCE_S = 0.01
_CLOCK_HISTORY = 4096  # /clock samples kept to map receive times to sim time


@dataclass(frozen=True)
class RecordedTopic:
    """A topic to record.

    :param name: topic name, relative (resolved in the node's namespace) or absolute.
    :param type_name: ``pkg/msg/Type``; ``''`` to take it from the graph once published.
    :param reliable: RELIABLE (True) or BEST_EFFORT subscription.
    :param pub_depth: the publishers' KEEP_LAST depth (stored as the offered QoS).
    :param transient_local: subscribe TRANSIENT_LOCAL, so what the publishers keep for late
        joiners (``/rosout``) is recorded too.
    """

    name: str
    type_name: str = ''
    reliable: bool = True
    pub_depth: int = 100
    transient_local: bool = False


@dataclass(frozen=True)
class RecorderConfig:
    """What the recorder records and where.

    :param out_dir: bag directory to create.
    :param topics: topics to record (see :func:`graph_topics`).
    :param all_topics: also record every other topic that appears on the graph.
    :param overwrite: replace an existing bag directory.
    :param clock: ``sim`` (lockstep timeline), ``ros`` (wall clock), or ``auto``
        (``sim`` when the node's ``use_sim_time`` is true).
    :param queue_depth: KEEP_LAST depth of the recorder's subscriptions, messages; deep so a
        writer pause (chunk compression) never loses a sample.
    :param discovery_period_s: how often the graph is checked for new topics, s.
    :param exclude: topics never recorded by ``all_topics``.
    :param take_coalesce_s: after a wake that took messages, wait this long before the
        next (s; :data:`TAKE_COALESCE_S`).
    """

    out_dir: str
    topics: tuple[RecordedTopic, ...] = ()
    all_topics: bool = False
    overwrite: bool = False
    clock: str = 'auto'
    queue_depth: int = 1000
    discovery_period_s: float = 0.5
    exclude: tuple[str, ...] = ('/rosout', '/parameter_events')
    take_coalesce_s: float = TAKE_COALESCE_S

    def __post_init__(self) -> None:
        if self.clock not in ('auto', 'sim', 'ros'):
            msg = f"clock must be 'auto', 'sim' or 'ros', got {self.clock!r}"
            raise ValueError(msg)
        if not 1 <= self.queue_depth <= 1_000_000:
            msg = f'queue_depth must be in [1, 1e6] messages, got {self.queue_depth}'
            raise ValueError(msg)
        if not 0.01 <= self.discovery_period_s <= 60.0:
            msg = f'discovery_period_s must be in [0.01, 60] s, got {self.discovery_period_s}'
            raise ValueError(msg)
        if not 0.0 <= self.take_coalesce_s <= 0.1:
            msg = f'take_coalesce_s must be in [0, 0.1] s, got {self.take_coalesce_s}'
            raise ValueError(msg)


@dataclass(frozen=True)
class TopicCounters:
    """Per-topic counts.

    :param received: messages taken from DDS.
    :param recorded: messages written to the bag.
    :param published: messages the publisher sent since the first one received, from its
        publication sequence numbers (meaningful with one publisher; 0 if unknown).
    :param last_publish_ns: when the newest recorded message was published: a message
        published after a process died is from its successor (``--allow-restart``).
    """

    received: int
    recorded: int
    published: int
    #: the latest publish time (DDS source timestamp, ns) among the recorded messages; 0
    #: before the first
    last_publish_ns: int = 0

    @property
    def lost(self) -> int:
        """Messages published but never received (sequence gaps), for one publisher."""
        return max(0, self.published - self.received)


def graph_topics(names: Sequence[str] | None = None) -> tuple[RecordedTopic, ...]:
    """The rig's topics from :mod:`teleop_ndob_ros.topics`, all (the graph's and
    ``RECORDED_EXTRA``: ``/parameter_events``) or the given names.

    A name that is not one of the rig's may carry its type as ``name:pkg/msg/Type``;
    otherwise its type is taken from the graph.
    """
    if names is None:
        return tuple(recorded_topic(t) for t in (*GRAPH_TOPICS, *RECORDED_EXTRA))
    out = []
    for spec in names:
        name, _, type_name = spec.partition(':')
        known = BY_NAME.get(name) or BY_NAME.get(name.lstrip('/'))
        if known is not None and not type_name:
            out.append(RecordedTopic(name, known.type_name, known.reliable, known.pub_depth))
        else:
            out.append(RecordedTopic(name, normalize_type_name(type_name) if type_name else ''))
    return tuple(out)


def recorded_topic(topic: Topic, *, transient_local: bool = False) -> RecordedTopic:
    """A :class:`~teleop_ndob_ros.topics.Topic` of the rig as a topic to record."""
    return RecordedTopic(topic.name, topic.type_name, topic.reliable, topic.pub_depth,
                         transient_local)


#: called in the take thread for each message of a topic: ``tap(cdr_bytes, receive_ns)``
Tap = Callable[[bytes, int], None]


def _msg_class(type_name: str) -> Any:
    pkg, ns, name = normalize_type_name(type_name).split('/')
    try:
        cls = getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    except (ImportError, AttributeError):
        msg = f'message type {type_name} is not installed (no python module {pkg}.{ns})'
        raise BagError(msg) from None
    # What Node.create_subscription does first: load the C type support.
    cls.__class__.__import_type_support__()
    return cls


def _policy_name(value: Any) -> str:
    return str(getattr(value, 'name', value)).lower()


def _duration_ns(value: Any) -> int | None:
    ns = int(getattr(value, 'nanoseconds', 0))
    return None if ns >= _INFINITE_NS or ns < 0 else ns


def _qos_spec(qos: Any) -> QosProfileSpec:
    """rclpy QoSProfile (from the graph) -> the profile stored in the bag."""
    try:
        return QosProfileSpec(
            history=_policy_name(qos.history), depth=int(qos.depth),
            reliability=_policy_name(qos.reliability), durability=_policy_name(qos.durability),
            deadline_ns=_duration_ns(qos.deadline), lifespan_ns=_duration_ns(qos.lifespan),
            liveliness=_policy_name(qos.liveliness),
            liveliness_lease_duration_ns=_duration_ns(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))
    except BagError:
        return QosProfileSpec()


class _Entry:
    """One recorded topic: its rcl subscription, channel and counters."""

    __slots__ = ('channel', 'handle', 'index', 'last_pub', 'max_seq', 'min_seq', 'msg_class',
                 'name', 'received', 'recorded', 'stamped', 'tap', 'type_name')

    def __init__(self, index: int, name: str, type_name: str, msg_class: Any, handle: Any,
                 channel: int) -> None:
        self.index = index
        self.name = name
        self.type_name = type_name
        self.msg_class = msg_class
        self.handle = handle
        self.channel = channel
        # The rig's per-sample topics carry their sample's stamp; another stamp (a
        # ParameterEvent's, a Log's) is not on the sample grid.
        known = BY_NAME.get(name) or BY_NAME.get(name.lstrip('/'))
        self.stamped = known in GRAPH_TOPICS and has_leading_stamp(type_name)
        self.received = 0
        self.recorded = 0
        self.min_seq = 0
        self.max_seq = 0
        self.last_pub = 0
        self.tap: Tap | None = None


class RecorderNode(Node):
    """Records topics into a rosbag2 MCAP bag (see the module docstring for the clocks).

    :param config: what to record and where.
    :param node_name: ROS node name.
    :param run_record: stored as the bag's run record (parameters, command line, ...).
    :param taps: per topic, a :data:`Tap` called in the take thread with each message (the
        runner's diagnostics, log relay and stream watch); it must be quick and must not
        raise (an exception is counted in :attr:`tap_errors` and ignored).
    :param node_kwargs: passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).
    :raises BagError: if the bag cannot be created or a given type is not installed; this
        happens here, before anything spins.
    """

    def __init__(self, config: RecorderConfig, *, node_name: str = 'recorder',
                 run_record: Mapping[str, object] | None = None,
                 taps: Mapping[str, Tap] | None = None, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config
        self._taps = {self.resolve_topic_name(k): v for k, v in (taps or {}).items()}
        self.tap_errors = 0
        use_sim = bool(self.get_parameter('use_sim_time').value)
        self.clock_mode = ('sim' if use_sim else 'ros') if config.clock == 'auto' else \
            config.clock
        self._writer = BagWriter(config.out_dir, overwrite=config.overwrite,
                                 custom_data={CLOCK_KEY: self.clock_mode})
        self._entries: list[_Entry] = []
        self._by_name: dict[str, _Entry] = {}
        self._pending: dict[str, RecordedTopic] = {}
        self._skipped: set[str] = set()
        self._lock = threading.Lock()
        self._generation = 0
        self._stop = False
        self._closed = False
        self._queue: deque[list[tuple[int, bytes, int, int, int]]] = deque()
        self._queued = threading.Event()
        self._write_error: BagError | None = None
        self._clock_recv: list[int] = []
        self._clock_src: list[int] = []
        self._clock_sim: list[int] = []
        self._clock_handle: Any = None
        self._clock_entry: _Entry | None = None
        self._sim_now_ns: int | None = None
        self._clock_class = _msg_class(CLOCK_TYPE)
        self._wake = _rclpy.GuardCondition(self.context.handle)
        try:
            self._writer.add_metadata(RECORDER_RECORD_NAME, {
                'clock': self.clock_mode,
                'node': self.get_fully_qualified_name(),
                'package_version': __version__,
                'topics': json.dumps([t.name for t in config.topics]),
                'all_topics': json.dumps(config.all_topics),
                'started_wall_ns': str(time.time_ns()),
            })
            if run_record is not None:
                self._writer.add_run_record(run_record)
            for topic in config.topics:
                if topic.type_name:
                    self._subscribe(topic.name, topic.type_name,
                                    QosProfileSpec(depth=topic.pub_depth,
                                                   reliability='reliable' if topic.reliable
                                                   else 'best_effort'),
                                    reliable=topic.reliable,
                                    transient_local=topic.transient_local)
                else:
                    self._pending[self.resolve_topic_name(topic.name)] = topic
            if self.clock_mode == 'sim' and self._clock_entry is None:
                clock_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                                       depth=config.queue_depth,
                                       reliability=ReliabilityPolicy.RELIABLE,
                                       durability=DurabilityPolicy.VOLATILE)
                with self.handle:
                    self._clock_handle = _rclpy.Subscription(
                        self.handle, self._clock_class, _CLOCK_TOPIC,
                        clock_qos.get_c_qos_profile())
        except BaseException:
            self._writer.close()
            self._destroy_handles()
            raise
        self._rx = threading.Thread(target=self._take_loop, name='recorder-take', daemon=True)
        self._wr = threading.Thread(target=self._write_loop, name='recorder-write', daemon=True)
        try:
            self._rx.start()
            self._wr.start()
            if config.all_topics or self._pending:
                self._discovery = self.create_timer(config.discovery_period_s, self._on_timer)
            self.get_logger().info(
                f'recording {len(self._entries)} topics into {self._writer.path} '
                f'(timeline: {"sim time" if self.clock_mode == "sim" else "ROS wall clock"})')
        except BaseException:
            # e.g. Ctrl-C right now: the caller never gets the node, so close the bag here.
            self.close()
            raise

    # --- subscriptions ---

    def _subscribe(self, name: str, type_name: str, offered: Sequence[QosProfileSpec] |
                   QosProfileSpec, *, reliable: bool, transient_local: bool = False) -> None:
        resolved = self.resolve_topic_name(name)
        full_type = normalize_type_name(type_name)
        with self._lock:
            if resolved in self._by_name:
                return
        msg_class = _msg_class(full_type)
        channel = self._writer.add_topic(resolved, full_type, qos=offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.config.queue_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else
            ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else
            DurabilityPolicy.VOLATILE)
        with self.handle:
            handle = _rclpy.Subscription(self.handle, msg_class, resolved,
                                         qos.get_c_qos_profile())
        with self._lock:
            entry = _Entry(len(self._entries), resolved, full_type, msg_class, handle, channel)
            entry.tap = self._taps.get(resolved)
            self._entries.append(entry)
            self._by_name[resolved] = entry
            if resolved == _CLOCK_TOPIC:
                self._clock_entry = entry
            self._generation += 1
        self._wake.trigger_guard_condition()

    def _on_timer(self) -> None:
        """Subscribe to topics whose type is now known (``all_topics`` or untyped names)."""
        try:
            graph = self.get_topic_names_and_types()
        except Exception as exc:  # the graph API raises rclpy errors once shutting down
            self.get_logger().debug(f'graph query failed: {exc}')
            return
        for name, types in graph:
            if name in self._by_name or name in self._skipped or name in self.config.exclude:
                continue
            if name not in self._pending and not self.config.all_topics:
                continue
            if len(types) != 1:
                self.get_logger().warning(f'not recording {name}: it has types {types}')
                self._skipped.add(name)
                continue
            infos = self.get_publishers_info_by_topic(name)
            if not infos:
                continue
            offered = [_qos_spec(i.qos_profile) for i in infos]
            reliable = all(q.reliability == 'reliable' for q in offered)
            transient = all(q.durability == 'transient_local' for q in offered)
            try:
                self._subscribe(name, types[0], offered, reliable=reliable,
                                transient_local=transient)
            except BagError as exc:
                self.get_logger().warning(f'not recording {name}: {exc}')
                self._skipped.add(name)
                continue
            self._pending.pop(name, None)
            self.get_logger().info(f'recording {name} ({types[0]})')

    # --- the two threads ---

    def _take_loop(self) -> None:
        """Wait on the subscriptions; append what arrives; never touch the bag."""
        ctx = self.context
        generation = -1
        wait_set: Any = None
        entries: list[_Entry] = []
        ptrs: dict[int, _Entry] = {}
        clock_handle = self._clock_handle
        coalesce_s = self.config.take_coalesce_s
        while not self._stop and ctx.ok():
            if generation != self._generation:
                with self._lock:
                    generation = self._generation
                    entries = [e for e in self._entries if e.handle is not None]
                ptrs = {e.handle.pointer: e for e in entries}
                if self._clock_entry is not None:
                    clock_handle = self._clock_entry.handle
                n = len(entries) + (1 if clock_handle is not None and
                                    self._clock_entry is None else 0)
                wait_set = _rclpy.WaitSet(n, 1, 0, 0, 0, 0, ctx.handle)
            wait_set.clear_entities()
            for e in entries:
                wait_set.add_subscription(e.handle)
            if clock_handle is not None and self._clock_entry is None:
                wait_set.add_subscription(clock_handle)
            wait_set.add_guard_condition(self._wake)
            try:
                wait_set.wait(100_000_000)  # 0.1 s: notice shutdown without a signal
            except Exception:  # the context went away under us
                break
            ready = wait_set.get_ready_entities('subscription')
            if ready:
                self._take_ready([ptrs[p] for p in ready if p in ptrs], clock_handle)
                time.sleep(coalesce_s)

    def _take_clock(self, handle: Any, raw: list[tuple[int, bytes, int, int, int]]) -> None:
        """Take every waiting /clock sample into the receive-time -> sim-time history."""
        clock_entry = self._clock_entry
        cls = clock_entry.msg_class if clock_entry is not None else self._clock_class
        while True:
            got = handle.take_message(cls, True)
            if got is None:
                return
            data, info = got
            recv = info['received_timestamp'] or time.time_ns()
            sim = leading_stamp_ns(data)
            self._clock_recv.append(recv)
            self._clock_src.append(info['source_timestamp'] or recv)
            self._clock_sim.append(sim)
            self._sim_now_ns = sim
            if clock_entry is not None:
                clock_entry.received += 1
                raw.append((clock_entry.index, data, recv, info['source_timestamp'],
                            info['publication_sequence_number'] or 0))

    def _take_ready(self, ready: list[_Entry], clock_handle: Any) -> None:
        """Take everything waiting on ``ready``; queue (index, bytes, log, publish, seq)."""
        raw: list[tuple[int, bytes, int, int, int]] = []
        sim = self.clock_mode == 'sim'
        clock_first = sim and clock_handle is not None
        if clock_first:
            self._take_clock(clock_handle, raw)
        for e in ready:
            if clock_first and e is self._clock_entry:
                continue
            take = e.handle.take_message
            cls = e.msg_class
            append = raw.append
            idx = e.index
            tap = e.tap
            n = 0
            while True:
                got = take(cls, True)
                if got is None:
                    break
                data, info = got
                append((idx, data, info['received_timestamp'], info['source_timestamp'],
                        info['publication_sequence_number'] or 0))
                n += 1
                if tap is not None:
                    try:
                        tap(data, info['received_timestamp'] or time.time_ns())
                    except Exception:  # a tap must never stop the recording
                        self.tap_errors += 1
            e.received += n
        if not raw and not clock_first:
            return
        if clock_first:
            # A /clock that arrived before a message taken above is now in the history,
            # so each message gets the sim time of the last /clock received before it.
            self._take_clock(clock_handle, raw)
            batch = [self._sim_times(item) for item in raw]
            del self._clock_recv[:-_CLOCK_HISTORY]
            del self._clock_src[:-_CLOCK_HISTORY]
            del self._clock_sim[:-_CLOCK_HISTORY]
        else:
            now = time.time_ns()
            batch = [(i, d, r or now, s or r or now, q) for i, d, r, s, q in raw]
        if batch:
            self._queue.append(batch)
            # set only when clear: the writer clears before it drains the queue, so a batch
            # appended while the flag is set is drained anyway (Event.set notifies: 2 % of
            # a lockstep step's GIL time when done for every batch)
            if not self._queued.is_set():
                self._queued.set()

    def _sim_times(self, item: tuple[int, bytes, int, int, int],
                   ) -> tuple[int, bytes, int, int, int]:
        """(index, bytes, log, publish, seq) on the sim timeline: log = publish = the stamp of
        the message's sample."""
        idx, data, recv, src, seq = item
        e = self._entries[idx]
        if e is self._clock_entry or e.stamped:
            log = leading_stamp_ns(data)
            if log >= 0:
                return idx, data, log, log, seq
        # Unstamped (or a bad stamp): the last /clock published before this message was.
        if src:
            i = bisect.bisect_right(self._clock_src, src) - 1
        else:
            i = bisect.bisect_right(self._clock_recv, recv) - 1
        log = self._clock_sim[i] if i >= 0 else (self._clock_sim[0] if self._clock_sim
                                                  else 0)
        return idx, data, log, log, seq

    def _write_loop(self) -> None:
        """Move queued batches into the bag; close chunks on time when idle."""
        writer = self._writer
        while True:
            self._queued.wait(0.1)
            self._queued.clear()
            while self._queue:
                self._write_batch(self._queue.popleft())
            if self._write_error is None:
                try:
                    writer.flush_if_due()
                except BagError as exc:
                    self._fail(exc)
            if self._stop and not self._queue and not self._rx.is_alive():
                return

    def _write_batch(self, batch: list[tuple[int, bytes, int, int, int]]) -> None:
        """Write one taken batch with :meth:`BagWriter.write_many` (one lock and one call for
        the batch: 1.7 against 2.9 us a message through :meth:`BagWriter.write`, measured);
        a batch whose write fails counts as not recorded, all of it (recording stops)."""
        if self._write_error is not None:
            return
        entries = self._entries
        items: list[tuple[int, bytes, int, int, int]] = []
        append = items.append
        for idx, data, log, pub, seq in batch:
            e = entries[idx]
            if seq:
                if e.min_seq == 0 or seq < e.min_seq:
                    e.min_seq = seq
                if seq > e.max_seq:
                    e.max_seq = seq
            e.recorded += 1
            if pub > e.last_pub:
                e.last_pub = pub
            append((e.channel, data, log, pub, seq))
        try:
            self._writer.write_many(items)
        except BagError as exc:
            for idx, *_rest in batch:
                entries[idx].recorded -= 1
            self._fail(exc)

    def _fail(self, exc: BagError) -> None:
        self._write_error = exc
        self.get_logger().error(f'recording stopped: {exc}')

    # --- API ---

    @property
    def bag_path(self) -> str:
        """The bag directory."""
        return str(self._writer.path)

    @property
    def writer(self) -> BagWriter:
        """The bag writer (thread-safe): the runner's viewer adds its topics through it."""
        return self._writer

    @property
    def sim_now_ns(self) -> int | None:
        """Last /clock value received (sim timeline only), ns."""
        return self._sim_now_ns

    @property
    def alive(self) -> bool:
        """Both threads (take, write) are running."""
        return self._rx.is_alive() and self._wr.is_alive()

    @property
    def write_error(self) -> BagError | None:
        """The error that stopped recording (e.g. disk full), if any."""
        return self._write_error

    def counters(self) -> dict[str, TopicCounters]:
        """Per-topic received / recorded / published counts."""
        with self._lock:
            entries = list(self._entries)
        return {e.name: TopicCounters(
            e.received, e.recorded, e.max_seq - e.min_seq + 1 if e.max_seq else 0, e.last_pub)
            for e in entries}

    def close(self, final_records: Callable[[], Mapping[str, Mapping[str, str]]] | None = None
              ) -> None:
        """Stop taking, write what was received, close the bag. Idempotent.

        :param final_records: called once everything received is written, before the bag is
            finished: metadata records (name -> string map) to append, e.g. the run's verdict
            as a last run record.
        """
        if self._closed:
            return
        self._closed = True
        self._stop = True
        self._wake.trigger_guard_condition()
        if self._rx.ident is not None:
            self._rx.join()
        # What DDS already received is recorded too.
        with self._lock:
            entries = [e for e in self._entries if e.handle is not None]
        clock = self._clock_entry.handle if self._clock_entry is not None else \
            self._clock_handle
        if self.context.ok():
            with contextlib.suppress(Exception):  # the context may go down meanwhile
                self._take_ready(entries, clock)
        self._queued.set()
        if self._wr.ident is not None:
            self._wr.join()
        else:
            while self._queue:
                self._write_batch(self._queue.popleft())
        if final_records is not None:
            try:
                records = final_records()
            except Exception as exc:  # the bag must close whatever the caller's bug
                self.get_logger().error(f'final records failed: {type(exc).__name__}: {exc}')
                records = {}
            if self._write_error is None:
                try:
                    for name, data in records.items():
                        self._writer.add_metadata(name, data)
                except BagError as exc:
                    self._fail(exc)
        self._writer.close()
        self._destroy_handles()
        counts = self.counters()
        total = sum(c.recorded for c in counts.values())
        self.get_logger().info(f'closed {self._writer.path}: {total} messages')

    def _destroy_handles(self) -> None:
        for e in getattr(self, '_entries', []):
            if e.handle is not None:
                e.handle.destroy_when_not_in_use()
                e.handle = None
        if self._clock_handle is not None:
            self._clock_handle.destroy_when_not_in_use()
            self._clock_handle = None

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def create_recorder(config: RecorderConfig, *, executor: Executor | None = None,
                    run_record: Mapping[str, object] | None = None,
                    **node_kwargs: Any) -> RecorderNode:
    """Make a :class:`RecorderNode` (in ``node_kwargs['context']``) and add it to ``executor``.

    For the ``run`` command: the bag exists and the subscriptions are matched-able when this
    returns; call ``node.destroy_node()`` to close the bag.
    """
    node = RecorderNode(config, run_record=run_record, **node_kwargs)
    if executor is not None:
        executor.add_node(node)
    return node


def build_parser() -> argparse.ArgumentParser:
    """Arguments of the ``recorder`` console script."""
    p = argparse.ArgumentParser(prog='recorder', description=__doc__.split('\n\n')[0])
    p.add_argument('--out', required=True, metavar='DIR', help='bag directory to create')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help="topics to record ('name' or 'name:pkg/msg/Type'); default: the "
                        "rig's topics (teleop_ndob_ros/topics.py)")
    p.add_argument('--all', action='store_true',
                   help='also record every other topic that appears on the graph')
    p.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    p.add_argument('--clock', choices=('auto', 'sim', 'ros'), default='auto',
                   help='timeline: sim time (lockstep), ROS wall clock, or auto '
                        '(sim when use_sim_time is true)')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``recorder --out DIR [--topics ...] [--all]`` (ROS arguments after ``--ros-args``)."""
    from rclpy.utilities import remove_ros_args

    args_in = list(sys.argv if argv is None else ['recorder', *argv])
    args = build_parser().parse_args(remove_ros_args(args_in)[1:])
    try:
        topics = graph_topics(args.topics) if args.topics or not args.all else ()
        config = RecorderConfig(out_dir=args.out, topics=topics, all_topics=args.all,
                                overwrite=args.overwrite, clock=args.clock)
    except (BagError, ValueError) as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        return 2
    with stop_signals() as stop:  # Ctrl-C stops the loop, not the context (nodes/stop_signals)
        return _record(config, args_in, stop)


def _record(config: RecorderConfig, args_in: list[str], stop: list[int] | None) -> int:
    """:func:`main` once the signals are ours (``stop``; ``None``: rclpy's)."""
    from rclpy.experimental import EventsExecutor

    rclpy.init(args=args_in, signal_handler_options=handler_options(stop))
    node: RecorderNode | None = None
    executor: Executor | None = None
    try:
        node = RecorderNode(config, run_record={'argv': args_in})
        executor = EventsExecutor()
        executor.add_node(node)
        # EventsExecutor.spin() of rclpy 7.1.6 busy-loops here without dispatching timers
        # and does not return on SIGINT (measured); spin_once does both right.
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
