"""The bag player node of ``teleop-ndob replay`` (and of a realtime ``--master replay:BAG``).

:class:`ReplayNode` plays a bag the way ``ros2 bag play`` does, with its flag names and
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
profile from :mod:`teleop_ndob_ros.topics` for the graph's topics, else reliable; a
reliable publisher keeps :data:`HISTORY_S` of messages at the played rate.

It loses nothing by default (``docs/bags.md``): it waits for every topic's subscribers
(``--wait-for-subscribers``), paces itself to their acknowledgements every half history
(``--wait-for-all-acked``, ``ros2 bag play``'s name), and reports what each subscriber
acknowledged (:meth:`ReplayNode.ack_report`). ``/clock`` ticks are published from the
player thread between messages, and skipped when late, so no clock rate starves playback.

The command line (``teleop-ndob replay``, ``python -m teleop_ndob_ros.graph.replay``) is
:mod:`teleop_ndob_ros.graph.replay`; the options and pacing parts are :mod:`.playback`.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, ReliabilityPolicy

from .. import topics as tp
from ..bag.reader import BagMessage, BagReader
from .playback import (
    DISCOVERY_SETTLE_S,
    HISTORY_S,
    STAMP,
    UNKNOWN_NODE,
    Playhead,
    ReplayOptions,
    SubscriberAcks,
    TopicAcks,
    gid_text,
    history_depth,
    message_class,
    qos_profile,
    ros_args,
    select_topics,
)


class ReplayNode(Node):
    """Plays a bag (see the module docstring). Add it to an executor, call :meth:`start`,
    wait for :attr:`done`.

    :param bag: bag directory or ``.mcap`` file.
    :param options: the ``ros2 bag play`` options.
    :param node_name: the node's name.
    :param node_kwargs: passed to ``rclpy.node.Node``: ``context`` (default: the global
        one), ``namespace`` (recorded names are absolute, so only remapping
        rules move them).
    :param on_message: called as ``on_message(msg)`` after each publish (tests, progress).
    :param on_note: called with each line the player has to say (waiting, timeouts);
        default: the node's logger.
    :param restamp: topics (recorded names) whose header stamp (bytes 4..12 of the CDR) is
        rewritten to this node's ROS clock at publish: the realtime master replay, whose
        consumers check stamps against their own clock.
    :param transform: ``transform(topic, data, now_ns)``: the bytes to publish for a
        message (after ``restamp``; ``now_ns`` is the ROS time it is sent at): the realtime
        master replay re-tags (:class:`~.master_replay.Retagger`).
    :raises ReplayError: on a bad option or a topic that cannot be replayed.
    :raises BagReadError: if the bag cannot be read.
    """

    def __init__(self, bag: str | os.PathLike[str], *, options: ReplayOptions | None = None,
                 node_name: str = 'teleop_replay',
                 on_message: Callable[[BagMessage], None] | None = None,
                 on_note: Callable[[str], None] | None = None,
                 restamp: Sequence[str] = (),
                 transform: Callable[[str, bytes, int], bytes] | None = None,
                 **node_kwargs: Any) -> None:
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
        super().__init__(node_name, cli_args=ros_args(self.options.remap),
                         start_parameter_services=False, **node_kwargs)
        self._replay_pubs: dict[str, Any] = {}
        self.acks: dict[str, TopicAcks] = {}
        for n in self.replay_topics:
            qos = qos_profile(n)
            reliable = qos.reliability == ReliabilityPolicy.RELIABLE
            if reliable:
                info = self.reader.topics[n]
                qos.depth = history_depth(qos.depth, info.rate_hz, info.message_count,
                                          self.options.rate)
            self._replay_pubs[n] = self.create_publisher(classes[n], n, qos)
            self.acks[n] = TopicAcks(reliable=reliable, depth=qos.depth)
        self.start_ns = self.reader.start_ns
        self.end_ns = self.reader.end_ns
        self._from_ns = self.start_ns + int(round(self.options.start_offset_s * 1e9))
        self._head = Playhead(self._from_ns, self.options.rate, paused=True)
        self._on_message = on_message
        logger = self.get_logger()  # type: ignore[no-untyped-call]
        self._on_note = on_note if on_note is not None else logger.info
        self._restamp = {n for n in self.replay_topics if n.lstrip('/') in
                         {r.lstrip('/') for r in restamp}}
        self._transform = transform
        self.published: dict[str, int] = dict.fromkeys(self.replay_topics, 0)
        self._since_check: dict[str, int] = dict.fromkeys(self.replay_topics, 0)
        #: Wall seconds playback was held back waiting for acknowledgements.
        self.paced_s = 0.0
        #: ``/clock`` ticks published and ticks skipped because the player was busy.
        self.clock_ticks = 0
        self.clock_skipped = 0
        #: Set when the player has waited for subscribers and plays (or waits for resume).
        self.ready = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._clock_pub = None
        self._next_tick = 0.0
        if self.options.clock_hz > 0:
            self._clock_pub = self.create_publisher(self._clock_cls, tp.CLOCK.name,
                                                    qos_profile(tp.CLOCK.name))
            self._clock_period = 1.0 / self.options.clock_hz

    # -- control ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the player thread: it waits for subscribers (``wait_for_subscribers_s``),
        then for :meth:`resume` if ``start_paused``, then plays."""
        if self._thread is not None:
            return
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

    def ack_report(self) -> list[str]:
        """One line per topic: published, and what each subscriber acknowledged."""
        out = []
        waited = self.options.wait_for_all_acked_ms >= 0
        for name, acks in self.acks.items():
            n = self.published[name]
            head = f'{name}: {n} published'
            if not acks.reliable:
                out.append(f'{head}; best effort: subscribers do not acknowledge')
                continue
            if not acks.subscribers:
                out.append(f'{head}; no subscriber')
                continue
            if not waited:
                out.append(f'{head}; acknowledgements not awaited (--wait-for-all-acked -1)')
                continue
            parts = []
            for s in acks.subscribers.values():
                if s.first_seen == 0 and s.acked == n:
                    parts.append(f'{s.node} acknowledged all {n}')
                elif s.first_seen > 0 and s.acked == n - s.first_seen:
                    parts.append(f'{s.node} acknowledged the {s.acked} published after it '
                                 'matched')
                else:
                    parts.append(f'{s.node} acknowledged {s.acked} of {n - s.first_seen} '
                                 '(timed out or left)')
                if s.keep_last is not None and s.keep_last < s.acked:
                    parts[-1] += (f' into a KEEP_LAST {s.keep_last} queue (it drops the oldest '
                                  'if its callbacks fall behind)')
            out.append(f'{head}; ' + '; '.join(parts))
        return out

    # -- work ------------------------------------------------------------------------------
    def _messages(self) -> Iterator[BagMessage]:
        for msg in self.reader.messages(self.replay_topics):
            if msg.log_time_ns >= self._from_ns:
                yield msg

    def _wait_for_subscribers(self) -> None:
        timeout = self.options.wait_for_subscribers_s
        if timeout <= 0 or not self.replay_topics:
            return
        t0 = time.monotonic()

        def missing() -> list[str]:
            return [n for n, p in self._replay_pubs.items() if p.get_subscription_count() == 0]

        left = missing()
        while left and time.monotonic() - t0 < timeout:
            if not self._head.sleep(0.02):
                return
            left = missing()
        if left:
            self._on_note(f'no subscriber on {", ".join(left)} after {timeout:g} s '
                          '(--wait-for-subscribers): playing anyway')
        else:
            self._on_note(f'subscribers matched on all {len(self.replay_topics)} topics '
                          f'after {time.monotonic() - t0:.2f} s')
        if len(left) < len(self.replay_topics):
            # Matching is two-way: a subscriber may not have matched this writer yet when
            # the writer has matched it, and a VOLATILE reader drops what came before.
            self._head.sleep(DISCOVERY_SETTLE_S)

    def _snapshot(self, name: str) -> list[str]:
        """Note the topic's subscribers (first seen now) and return their GIDs."""
        pub = self._replay_pubs[name]
        acks = self.acks[name]
        gids = []
        for info in self.get_subscriptions_info_by_topic(pub.topic_name):
            gid = gid_text(info.endpoint_gid)
            gids.append(gid)
            node = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
            if gid not in acks.subscribers:
                q = info.qos_profile
                keep_last = q.depth if q.history == HistoryPolicy.KEEP_LAST else None
                acks.subscribers[gid] = SubscriberAcks(node=node, gid=gid,
                                                       first_seen=self.published[name],
                                                       keep_last=keep_last)
            elif UNKNOWN_NODE in acks.subscribers[gid].node:
                acks.subscribers[gid].node = node  # the participant's data came later
        return gids

    def _wait_acked(self, pub: Any) -> bool:
        """``pub.wait_for_all_acked`` within ``wait_for_all_acked_ms``, in slices so that
        :meth:`stop` is not held up."""
        ms = self.options.wait_for_all_acked_ms
        end = None if ms == 0 else time.monotonic() + ms / 1000
        while not self._head.stopped:
            step = 0.1 if end is None else min(0.1, end - time.monotonic())
            if step <= 0:
                return False
            if pub.wait_for_all_acked(Duration(nanoseconds=int(step * 1e9))):
                return True
        return False

    def _checkpoint(self) -> None:
        """Wait until every subscriber acknowledged what was published, credit them, and
        take the wait off the timeline (:meth:`Playhead.hold`). Every half history, so a
        writer never overwrites a sample a subscriber still needs."""
        self._since_check = dict.fromkeys(self.replay_topics, 0)
        if self.options.wait_for_all_acked_ms < 0:
            return
        t0 = time.monotonic()
        for name, acks in self.acks.items():
            if not acks.reliable:
                continue
            gids = self._snapshot(name)
            if not gids:
                continue
            if self._wait_acked(self._replay_pubs[name]):
                for gid in gids:
                    sub = acks.subscribers[gid]
                    sub.acked = self.published[name] - sub.first_seen
                continue
            acks.timeouts += 1
            if acks.timeouts == 1 and not self._head.stopped:
                self._on_note(f'{name}: a subscriber did not acknowledge within '
                              f'{self.options.wait_for_all_acked_ms} ms '
                              '(--wait-for-all-acked); it may lose messages')
        waited = time.monotonic() - t0
        self._head.hold(waited)
        self.paced_s += waited

    def _tick(self) -> None:
        """Publish ``/clock`` at the playhead; ticks the thread was too busy for are
        skipped, not queued, so a high ``--clock`` rate cannot starve the messages."""
        assert self._clock_pub is not None
        ns = self._head.now()
        self._clock_pub.publish(self._clock_cls(
            clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        self.clock_ticks += 1
        now = time.monotonic()
        self._next_tick += self._clock_period
        if self._next_tick <= now:
            late = math.floor((now - self._next_tick) / self._clock_period) + 1
            self.clock_skipped += late
            self._next_tick += late * self._clock_period

    def _wait_for(self, bag_ns: int) -> bool:
        """Wait until ``bag_ns`` is due, publishing ``/clock`` meanwhile; False if stopped."""
        if self._clock_pub is None:
            return self._head.wait_until(bag_ns) is True
        while True:
            r = self._head.wait_until(bag_ns, wall_deadline=self._next_tick)
            if r is None:
                self._tick()
                continue
            return r

    def _play(self) -> None:
        try:
            self._wait_for_subscribers()
            for name in self.replay_topics:
                self._snapshot(name)
            self._head.jump(self._from_ns)
            if not self.options.start_paused:
                self._head.resume()
            self.ready.set()
            self._next_tick = time.monotonic()
            check_ns = int(HISTORY_S / 2 * self.options.rate * 1e9)  # bag time
            while not self._head.stopped:
                if self.options.delay_s > 0 and not self._head.sleep(self.options.delay_s):
                    return
                self._head.jump(self._from_ns)
                self._next_tick = time.monotonic()
                next_check = self._from_ns + check_ns
                for msg in self._messages():
                    if not self._wait_for(msg.log_time_ns):
                        return
                    name = msg.topic
                    data = msg.data
                    if name in self._restamp or self._transform is not None:
                        now_ns = self.get_clock().now().nanoseconds
                        if name in self._restamp:
                            sec, nsec = divmod(now_ns, 1_000_000_000)
                            data = bytes(data[:4]) + STAMP.pack(sec, nsec) + bytes(data[12:])
                        if self._transform is not None:
                            data = self._transform(name, bytes(data), now_ns)
                    self._replay_pubs[name].publish(data)
                    self.published[name] += 1
                    self._since_check[name] += 1
                    if (msg.log_time_ns >= next_check
                            or self._since_check[name] >= max(1, self.acks[name].depth // 2)):
                        self._checkpoint()
                        next_check = msg.log_time_ns + check_ns
                    if self._on_message is not None:
                        self._on_message(msg)
                if not self.options.loop:
                    break
            self._checkpoint()
        except BaseException as exc:  # handed to the owner through .error
            self.error = exc
        finally:
            self.done.set()
