"""Republish a bag: ``teleop-ndob replay BAG`` and the runner's ``--master replay:BAG``.

Two nodes:

* :class:`ReplayNode` plays a bag the way ``ros2 bag play`` does, with its flag names and
  meaning: the recorded CDR bytes are published unchanged (rclpy's ``Publisher.publish``
  takes ``bytes`` and calls ``publish_raw``; nothing is deserialized) on publishers of the
  recorded types, with the recorded inter-message timing (``log_time``) divided by
  ``--rate``. ``--start-offset S`` starts S seconds into the bag, ``--loop`` starts over
  at the end, ``--topics`` / ``--exclude-topics`` select topics by recorded name (or the
  name without the leading ``/``), ``--remap old:=new`` are ROS remapping rules given to the
  node (as ``ros2 bag play`` does), ``--clock [HZ]`` publishes ``/clock`` at HZ (40 Hz
  without a value) from the playback position on the bag's timeline (the recorded ``/clock``
  is then not replayed, so there is one time source), and ``--start-paused`` waits for
  :meth:`ReplayNode.resume`: on the command line, Enter on stdin or ``SIGUSR1``
  (``ros2 bag play`` resumes on Space or its ``~/resume`` service). QoS: the topic's
  profile from :mod:`teleop_ndob_ros.topics` for the graph's topics, else reliable,
  keep-last 100.

* :class:`LockstepReplayNode` is for a lockstep run whose master is a recording: it
  subscribes to ``/clock`` and, for every clock time ``T``, publishes the recorded
  ``master/joint_accelerations`` and then ``master/joint_states`` of the sample stamped
  ``T + offset_ns``, i.e. the k-th recorded master sample on ``/clock`` k. A clock time the
  bag has no sample for publishes nothing and is counted in :attr:`LockstepReplayNode.missing`.
  With ``offset_ns != 0`` the JointState stamp is rewritten to ``T`` (bytes 4..12 of the
  CDR); everything else is the recorded bytes.

:func:`make_master_replay` builds the right one for the runner. Run without the console
script as ``python -m teleop_ndob_ros.analysis.replay BAG ...``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .. import topics as tp
from ..bag.reader import BagMessage, BagReader
from ..nodes.qos import pub_qos
from .cli import add_replay_arguments

MASTER_TOPICS = (tp.MASTER_ACCEL.name, tp.MASTER_STATE.name)
_STAMP = struct.Struct('<iI')


class ReplayError(ValueError):
    """Replay cannot start: bad option, unknown topic, uninstalled message type."""


@dataclass(frozen=True)
class ReplayOptions:
    """``ros2 bag play`` options (same names and meaning).

    :param rate: playback speed factor (> 0).
    :param loop: start over at the end, forever.
    :param topics: only these topics (recorded name, or without the leading ``/``).
    :param exclude_topics: not these topics.
    :param remap: ROS remapping rules ``old:=new`` for the node.
    :param clock_hz: publish ``/clock`` at this rate (Hz); 0 = do not.
    :param start_offset_s: start this far into the bag (s).
    :param start_paused: wait for :meth:`ReplayNode.resume` before the first message.
    """

    rate: float = 1.0
    loop: bool = False
    topics: tuple[str, ...] = ()
    exclude_topics: tuple[str, ...] = ()
    remap: tuple[str, ...] = ()
    clock_hz: float = 0.0
    start_offset_s: float = 0.0
    start_paused: bool = False

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ReplayError(f'--rate {self.rate}: expected > 0')
        if not self.clock_hz >= 0:
            raise ReplayError(f'--clock {self.clock_hz}: expected a positive rate in Hz')
        if not self.start_offset_s >= 0:
            raise ReplayError(f'--start-offset {self.start_offset_s}: expected >= 0 s')
        for rule in self.remap:
            old, sep, new = rule.partition(':=')
            if not sep or not old or not new:
                raise ReplayError(f'--remap {rule!r}: expected old_topic:=new_topic')


def ros_args(remap: Sequence[str]) -> list[str]:
    """``--ros-args -r rule ...`` for a node's ``cli_args``."""
    out: list[str] = []
    for rule in remap:
        out += ['-r', rule]
    return ['--ros-args', *out] if out else []


def message_class(type_name: str) -> Any:
    """The installed Python class of ``pkg/msg/Type``.

    :raises ReplayError: if the package or type is not installed.
    """
    parts = type_name.split('/')
    if len(parts) != 3:
        raise ReplayError(f'type {type_name!r}: expected pkg/msg/Type')
    pkg, sub, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), name)
    except (ImportError, AttributeError):
        raise ReplayError(f'type {type_name}: not installed (no Python module '
                          f'{pkg}.{sub} with {name})') from None


def graph_topic(name: str) -> tp.Topic | None:
    """The graph topic a recorded name is (in any namespace), or None."""
    rel = name.lstrip('/')
    if '/' + rel == tp.CLOCK.name or rel == tp.CLOCK.name:
        return tp.CLOCK
    for t in tp.GRAPH_TOPICS:
        if t.name.startswith('/'):
            continue
        if rel == t.name or rel.endswith('/' + t.name):
            return t
    return None


def qos_profile(name: str) -> QoSProfile:
    """The QoS to publish a recorded topic with: the graph's publisher profile
    (:func:`teleop_ndob_ros.nodes.qos.pub_qos`) for its topics, else reliable keep-last 100."""
    t = graph_topic(name)
    if t is not None:
        return pub_qos(t)
    return QoSProfile(  # type: ignore[no-untyped-call]
        history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE)


def select_topics(reader: BagReader, options: ReplayOptions) -> list[str]:
    """The recorded topic names to replay, in the bag's order.

    :raises ReplayError: if ``--topics`` names a topic the bag does not have.
    """
    names = list(reader.topics)

    def match(pattern: str) -> list[str]:
        p = pattern if pattern.startswith('/') else '/' + pattern
        return [n for n in names if n in (pattern, p)]

    chosen = names
    if options.topics:
        wanted: set[str] = set()
        for pat in options.topics:
            found = match(pat)
            if not found:
                raise ReplayError(f'{reader.path}: --topics {pat}: no such topic; the bag has '
                                  f'{", ".join(names) or "none"}')
            wanted.update(found)
        chosen = [n for n in names if n in wanted]
    excluded = {n for pat in options.exclude_topics for n in match(pat)}
    if options.clock_hz > 0:
        excluded.add(tp.CLOCK.name)  # --clock is the time source; not two of them
    return [n for n in chosen if n not in excluded]


class _Playhead:
    """The playback position on the bag's timeline: bag ns = anchor + rate * wall elapsed,
    frozen while paused. Thread-safe; waits wake on pause, resume and stop."""

    def __init__(self, bag_ns: int, rate: float, *, paused: bool) -> None:
        self.rate = rate
        self._cv = threading.Condition()
        self._bag_anchor = bag_ns
        self._wall_anchor = time.monotonic()
        self._paused = paused
        self._stopped = False

    def now(self) -> int:
        with self._cv:
            return self._now()

    def _now(self) -> int:
        if self._paused:
            return self._bag_anchor
        return self._bag_anchor + int((time.monotonic() - self._wall_anchor) * self.rate * 1e9)

    def jump(self, bag_ns: int) -> None:
        with self._cv:
            self._bag_anchor, self._wall_anchor = bag_ns, time.monotonic()
            self._cv.notify_all()

    @property
    def paused(self) -> bool:
        return self._paused

    def pause(self) -> None:
        with self._cv:
            if not self._paused:
                self._bag_anchor, self._paused = self._now(), True
                self._cv.notify_all()

    def resume(self) -> None:
        with self._cv:
            if self._paused:
                self._wall_anchor, self._paused = time.monotonic(), False
                self._cv.notify_all()

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()

    def wait_until(self, bag_ns: int) -> bool:
        """Block until the playhead reaches ``bag_ns``; False if stopped."""
        with self._cv:
            while not self._stopped:
                if self._paused:
                    self._cv.wait()
                    continue
                ahead = (bag_ns - self._now()) / 1e9 / self.rate
                if ahead <= 0:
                    return True
                self._cv.wait(timeout=min(ahead, 0.5))
            return False


class ReplayNode(Node):
    """Plays a bag (see the module docstring). Add it to an executor (it needs spinning
    only for ``--clock``), call :meth:`start`, wait for :attr:`done`.

    :param bag: bag directory or ``.mcap`` file.
    :param options: the ``ros2 bag play`` options.
    :param context: the rclpy Context (default: the global one).
    :param node_name: the node's name.
    :param namespace: the node's namespace (recorded names are absolute, so only remapping
        rules move them).
    :param on_message: called as ``on_message(msg)`` after each publish (tests, progress).
    :raises ReplayError: on a bad option or a topic that cannot be replayed.
    :raises BagReadError: if the bag cannot be read.
    """

    def __init__(self, bag: str | os.PathLike[str], *, options: ReplayOptions | None = None,
                 context: Any = None, node_name: str = 'teleop_replay', namespace: str = '',
                 on_message: Callable[[BagMessage], None] | None = None) -> None:
        self.options = options if options is not None else ReplayOptions()
        self.reader = BagReader(bag)
        try:
            self.replay_topics = select_topics(self.reader, self.options)
            classes = {n: message_class(self.reader.topics[n].type_name)
                       for n in self.replay_topics}
            if self.options.clock_hz > 0:
                self._clock_cls = message_class(tp.CLOCK_TYPE)
        except BaseException:
            self.reader.close()
            raise
        super().__init__(node_name, namespace=namespace, context=context,
                         cli_args=ros_args(self.options.remap),
                         start_parameter_services=False)
        self._replay_pubs = {n: self.create_publisher(classes[n], n, qos_profile(n))
                             for n in self.replay_topics}
        self._reliable = [p for n, p in self._replay_pubs.items()
                          if qos_profile(n).reliability == ReliabilityPolicy.RELIABLE]
        self.start_ns = self.reader.start_ns
        self.end_ns = self.reader.end_ns
        self._from_ns = self.start_ns + int(round(self.options.start_offset_s * 1e9))
        self._head = _Playhead(self._from_ns, self.options.rate, paused=True)
        self._on_message = on_message
        self.published: dict[str, int] = dict.fromkeys(self.replay_topics, 0)
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._clock_pub = None
        if self.options.clock_hz > 0:
            self._clock_pub = self.create_publisher(self._clock_cls, tp.CLOCK.name,
                                                    qos_profile(tp.CLOCK.name))
            self.create_timer(1.0 / self.options.clock_hz, self._on_clock_timer)

    # -- control ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the player thread; it waits for :meth:`resume` if ``start_paused``."""
        if self._thread is not None:
            return
        self._head.jump(self._from_ns)
        if not self.options.start_paused:
            self._head.resume()
        self._thread = threading.Thread(target=self._play, name='replay', daemon=True)
        self._thread.start()

    @property
    def paused(self) -> bool:
        return self._head.paused

    def pause(self) -> None:
        self._head.pause()

    def resume(self) -> None:
        self._head.resume()

    def bag_time_ns(self) -> int:
        """The playback position on the bag's timeline, ns."""
        return self._head.now()

    def subscription_count(self, topic: str) -> int:
        """Subscriptions matched to the publisher of a recorded topic (or ``/clock``)."""
        if topic == tp.CLOCK.name and self._clock_pub is not None:
            return self._clock_pub.get_subscription_count()
        return self._replay_pubs[topic].get_subscription_count()

    def stop(self) -> None:
        """Stop playing (the node stays until :meth:`destroy_node`)."""
        self._head.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def destroy_node(self) -> None:
        """Stop, close the bag, destroy the node."""
        self.stop()
        self.reader.close()
        super().destroy_node()  # type: ignore[no-untyped-call]

    # -- work ------------------------------------------------------------------------------
    def _messages(self) -> Iterator[BagMessage]:
        for msg in self.reader.messages(self.replay_topics):
            if msg.log_time_ns >= self._from_ns:
                yield msg

    def _play(self) -> None:
        try:
            while True:
                for msg in self._messages():
                    if not self._head.wait_until(msg.log_time_ns):
                        return
                    self._replay_pubs[msg.topic].publish(msg.data)
                    self.published[msg.topic] += 1
                    if self._on_message is not None:
                        self._on_message(msg)
                if not self.options.loop:
                    break
                self._head.jump(self._from_ns)
            for pub in self._reliable:
                pub.wait_for_all_acked(Duration(seconds=1))
        except BaseException as exc:  # handed to the owner through .error
            self.error = exc
        finally:
            self.done.set()

    def _on_clock_timer(self) -> None:
        if self._clock_pub is None or self.done.is_set():
            return
        ns = self._head.now()
        self._clock_pub.publish(self._clock_cls(
            clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))


@dataclass
class _MasterSample:
    accel: bytes | None = None
    state: bytes | None = None


def master_samples(reader: BagReader) -> dict[int, _MasterSample]:
    """The recorded master samples by stamp (ns): JointState by header stamp, the
    accelerations (no header) by log time."""
    samples: dict[int, _MasterSample] = {}
    for msg in reader.messages([reader.resolve_topic(t) for t in MASTER_TOPICS]):
        if msg.topic.endswith(tp.MASTER_STATE.name):
            sec, nsec = _STAMP.unpack_from(msg.data, 4)
            samples.setdefault(sec * 1_000_000_000 + nsec, _MasterSample()).state = msg.data
        else:
            samples.setdefault(msg.log_time_ns, _MasterSample()).accel = msg.data
    return samples


class LockstepReplayNode(Node):
    """Publishes the recorded master sample stamped ``/clock + offset_ns`` on every
    ``/clock`` message (see the module docstring).

    :param bag: the bag with ``master/joint_states`` and ``master/joint_accelerations``.
    :param offset_ns: bag stamp = clock time + offset (0 when the run and the recording
        share ``start_time_s``).
    :param on_sample: called as ``on_sample(clock_ns, found)`` after each clock tick.
    """

    def __init__(self, bag: str | os.PathLike[str], *, context: Any = None,
                 node_name: str = 'master_replay', namespace: str = '',
                 remap: Sequence[str] = (), offset_ns: int = 0,
                 on_sample: Callable[[int, bool], None] | None = None) -> None:
        with BagReader(bag) as reader:
            for t in MASTER_TOPICS:
                reader.resolve_topic(t)  # raises BagReadError naming a missing topic
            self.samples = master_samples(reader)
        super().__init__(node_name, namespace=namespace, context=context,
                         cli_args=ros_args(remap), start_parameter_services=False)
        self.offset_ns = int(offset_ns)
        js, fa = message_class(tp.JOINT_STATE), message_class(tp.FLOAT64_ARRAY)
        self._pub_accel = self.create_publisher(fa, tp.MASTER_ACCEL.name,
                                                qos_profile(tp.MASTER_ACCEL.name))
        self._pub_state = self.create_publisher(js, tp.MASTER_STATE.name,
                                                qos_profile(tp.MASTER_STATE.name))
        self.create_subscription(message_class(tp.CLOCK_TYPE), tp.CLOCK.name, self._on_clock,
                                 qos_profile(tp.CLOCK.name), raw=True)
        self._on_sample = on_sample
        self.published = 0
        self.missing = 0
        self.done = threading.Event()
        self._last_ns = max(self.samples) if self.samples else 0

    def start(self) -> None:
        """Nothing to start: the node acts on ``/clock``."""

    def subscription_count(self, topic: str) -> int:
        """Subscriptions matched to ``master/joint_states`` or ``master/joint_accelerations``."""
        pub = self._pub_state if topic.endswith(tp.MASTER_STATE.name) else self._pub_accel
        return pub.get_subscription_count()

    def _on_clock(self, data: bytes) -> None:
        sec, nsec = _STAMP.unpack_from(data, 4)
        clock_ns = sec * 1_000_000_000 + nsec
        bag_ns = clock_ns + self.offset_ns
        s = self.samples.get(bag_ns)
        found = s is not None and s.state is not None
        if s is not None and s.state is not None:
            if s.accel is not None:
                self._pub_accel.publish(s.accel)  # before the state, as master_sim does
            state = s.state
            if self.offset_ns:
                state = state[:4] + _STAMP.pack(sec, nsec) + state[12:]
            self._pub_state.publish(state)
            self.published += 1
        else:
            self.missing += 1
        if bag_ns >= self._last_ns:
            self.done.set()
        if self._on_sample is not None:
            self._on_sample(clock_ns, found)


def make_master_replay(bag: str | os.PathLike[str], *, timing: str, context: Any = None,
                       namespace: str = '', remap: Sequence[str] = (), offset_ns: int = 0,
                       rate: float = 1.0) -> ReplayNode | LockstepReplayNode:
    """The master side of ``teleop-ndob run --master replay:BAG``.

    ``timing='lockstep'``: a :class:`LockstepReplayNode` (sample k on ``/clock`` k);
    ``'realtime'``: a :class:`ReplayNode` of the two master topics with their recorded
    timing (call ``start()`` once the graph is up). Add the node to the executor.
    """
    if timing == 'lockstep':
        return LockstepReplayNode(bag, context=context, namespace=namespace, remap=remap,
                                  offset_ns=offset_ns)
    if timing == 'realtime':
        opts = ReplayOptions(rate=rate, topics=MASTER_TOPICS, remap=tuple(remap))
        return ReplayNode(bag, options=opts, context=context, node_name='master_replay',
                          namespace=namespace)
    raise ReplayError(f"timing {timing!r}: expected 'lockstep' or 'realtime'")


# -- command line ---------------------------------------------------------------------------
def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    return ReplayOptions(rate=args.rate, loop=args.loop, topics=tuple(args.topics),
                         exclude_topics=tuple(args.exclude_topics), remap=tuple(args.remap),
                         clock_hz=args.clock, start_offset_s=args.start_offset,
                         start_paused=args.start_paused)


def _watch_stdin(player: ReplayNode) -> None:
    def run() -> None:
        for line in sys.stdin:
            del line
            player.resume()
            return
    threading.Thread(target=run, name='replay-stdin', daemon=True).start()


def run_replay_cli(args: argparse.Namespace) -> int:
    """``teleop-ndob replay``: play, spin until done (or forever with ``--loop``)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    options = options_from_args(args)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ReplayError(f'--domain-id {args.domain_id}: expected 0..232')
    ctx = Context()
    init_kw: dict[str, Any] = {'context': ctx}
    if args.domain_id is not None:
        init_kw['domain_id'] = args.domain_id
    rclpy.init(**init_kw)
    player: ReplayNode | None = None
    executor = SingleThreadedExecutor(context=ctx)
    try:
        player = ReplayNode(args.bag, options=options, context=ctx)
        executor.add_node(player)
        span = (player.end_ns - player.start_ns) / 1e9
        print(f'replay: {args.bag}: {len(player.replay_topics)} topics, {span:.3f} s at rate '
              f'{options.rate:g}', file=sys.stderr, flush=True)
        if options.start_paused:
            p = player
            signal.signal(signal.SIGUSR1, lambda *_: p.resume())
            _watch_stdin(player)
            print(f'replay: paused; press Enter or send SIGUSR1 (kill -USR1 {os.getpid()}) '
                  'to start', file=sys.stderr, flush=True)
        player.start()
        while not player.done.is_set():
            executor.spin_once(timeout_sec=0.05)
        if player.error is not None:
            raise ReplayError(f'replay stopped: {player.error}')
        total = sum(player.published.values())
        print(f'replay: published {total} messages', file=sys.stderr, flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if player is not None:
            executor.remove_node(player)
            player.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)  # type: ignore[attr-defined]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m teleop_ndob_ros.analysis.replay BAG [flags]``."""
    from ..argtypes import OneLineParser
    from ..bag.errors import BagError

    parser = OneLineParser(prog='python -m teleop_ndob_ros.analysis.replay',
                           description=__doc__.split('\n\n')[0])
    add_replay_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_replay_cli(args)
    except (ReplayError, BagError, OSError) as exc:
        print(f'replay: error: {exc}', file=sys.stderr, flush=True)
        return 2


if __name__ == '__main__':
    sys.exit(main())
