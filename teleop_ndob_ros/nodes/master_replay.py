"""The master side of ``teleop-ndob run --master replay:BAG``.

:class:`LockstepReplayNode` is for a lockstep run whose master is a recording: it
subscribes to ``/clock`` and, for every clock time ``T``, publishes the recorded
``master/joint_accelerations`` and then ``master/joint_states`` of the sample stamped
``T + offset_ns``, i.e. the k-th recorded master sample on ``/clock`` k. A clock time the
bag has no sample for publishes nothing and is counted in :attr:`LockstepReplayNode.missing`.
With ``offset_ns != 0`` the JointState stamp is rewritten to ``T`` (bytes 4..12 of the
CDR); everything else is the recorded bytes.

**Tags.** The rig's receivers accept the master's messages only when they are tagged under
the run's key (:mod:`.auth`), and a recording carries the tags of the run that made it
(under that run's key) or none (``simulate --record``). With the run's ``signer`` the
player re-tags each message it sends (:class:`Retagger`), at the stamp it is sent with, as
``master_sim`` tags its own; the master topics then need no exemption, and a stranger's
message on them is refused during a replay as in any run.

:func:`make_master_replay` builds the right player for the run's timing.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node

from .. import topics as tp
from ..bag.codec import parse_float64_multiarray, parse_joint_state
from ..bag.reader import BagReader
from .convert import Float64ArrayWriter, JointStateReader, JointStateWriter
from .playback import STAMP, ReplayError, ReplayOptions, message_class, qos_profile, ros_args
from .replay import ReplayNode

MASTER_TOPICS = (tp.MASTER_ACCEL.name, tp.MASTER_STATE.name)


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
            sec, nsec = STAMP.unpack_from(msg.data, 4)
            samples.setdefault(sec * 1_000_000_000 + nsec, _MasterSample()).state = msg.data
        else:
            samples.setdefault(msg.log_time_ns, _MasterSample()).accel = msg.data
    return samples


class Retagger:
    """Recorded master messages re-tagged under the run's key, as ``master_sim`` tags its
    own (:meth:`.auth.Signer.frame_id`, :meth:`.auth.Signer.label`): the recorded tag (of
    another run's key) or its absence replaced, nothing else changed. The messages are
    parsed by the bag codec and written by the nodes' own writers (:mod:`.convert`), about
    10 us per message, where rclpy's deserialize and serialize took 30-100 us (measured).

    :param signer: the run's :class:`.auth.Signer`.
    """

    def __init__(self, signer: Any) -> None:
        self.signer = signer
        self._states: dict[tuple[tuple[str, ...], tuple[str, ...]], JointStateWriter] = {}
        self._accels: dict[int, Float64ArrayWriter] = {}

    def state(self, data: bytes) -> bytes:
        """A ``master/joint_states`` message tagged at its own header stamp."""
        msg = parse_joint_state(data)
        arrays = (msg.position, msg.velocity, msg.effort)
        n = len(msg.name)
        if any(len(a) not in (0, n) for a in arrays):
            raise ReplayError(f'{tp.MASTER_STATE.name}: a recorded JointState with '
                              f'{n} names and arrays of {[len(a) for a in arrays]} values; '
                              'expected each array empty or one value per name')
        fields = tuple(f for f, a in zip(JointStateReader.FIELDS, arrays) if len(a))
        key = (tuple(msg.name), fields)
        w = self._states.get(key)
        if w is None:
            w = self._states[key] = JointStateWriter(message_class(tp.JOINT_STATE),
                                                     msg.name, fields)
        w.write(msg.stamp_ns, *[a if len(a) else None for a in arrays])
        w.set_frame_id(self.signer.frame_id(tp.MASTER_STATE.name, msg.stamp_ns, w.names,
                                            *w.arrays()))
        return w.serialized()

    def accel(self, data: bytes, stamp_ns: int) -> bytes:
        """A ``master/joint_accelerations`` message tagged as the sample at ``stamp_ns``."""
        _labels, values = parse_float64_multiarray(data)
        w = self._accels.get(len(values))
        if w is None:
            w = self._accels[len(values)] = Float64ArrayWriter(
                message_class(tp.FLOAT64_ARRAY), len(values),
                message_class('std_msgs/msg/MultiArrayDimension'))
        w.write(values)
        w.set_label(self.signer.label(tp.MASTER_ACCEL.name, stamp_ns, w.values))
        return w.serialized()


class LockstepReplayNode(Node):
    """Publishes the recorded master sample stamped ``/clock + offset_ns`` on every
    ``/clock`` message (see the module docstring).

    :param bag: the bag with ``master/joint_states`` and ``master/joint_accelerations``.
    :param offset_ns: bag stamp = clock time + offset (0 when the run and the recording
        share ``start_time_s``).
    :param on_sample: called as ``on_sample(clock_ns, found)`` after each clock tick.
    :param node_kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``).
    """

    def __init__(self, bag: str | os.PathLike[str], *, node_name: str = 'master_replay',
                 remap: Sequence[str] = (), offset_ns: int = 0,
                 on_sample: Callable[[int, bool], None] | None = None,
                 signer: Any = None, **node_kwargs: Any) -> None:
        with BagReader(bag) as reader:
            for t in MASTER_TOPICS:
                reader.resolve_topic(t)  # raises BagReadError naming a missing topic
            self.samples = master_samples(reader)
        super().__init__(node_name, cli_args=ros_args(remap), start_parameter_services=False,
                         **node_kwargs)
        self.offset_ns = int(offset_ns)
        js, fa = message_class(tp.JOINT_STATE), message_class(tp.FLOAT64_ARRAY)
        self._pub_accel = self.create_publisher(fa, tp.MASTER_ACCEL.name,
                                                qos_profile(tp.MASTER_ACCEL.name))
        self._pub_state = self.create_publisher(js, tp.MASTER_STATE.name,
                                                qos_profile(tp.MASTER_STATE.name))
        self.create_subscription(message_class(tp.CLOCK_TYPE), tp.CLOCK.name, self._on_clock,
                                 qos_profile(tp.CLOCK.name), raw=True)
        self._on_sample = on_sample
        self._retag = None if signer is None else Retagger(signer)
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
        sec, nsec = STAMP.unpack_from(data, 4)
        clock_ns = sec * 1_000_000_000 + nsec
        bag_ns = clock_ns + self.offset_ns
        s = self.samples.get(bag_ns)
        found = s is not None and s.state is not None
        if s is not None and s.state is not None:
            state = s.state
            if self.offset_ns:
                state = state[:4] + STAMP.pack(sec, nsec) + state[12:]
            accel = s.accel
            if self._retag is not None:
                state = self._retag.state(state)
                accel = None if accel is None else self._retag.accel(accel, clock_ns)
            if accel is not None:
                self._pub_accel.publish(accel)  # before the state, as master_sim does
            self._pub_state.publish(state)
            self.published += 1
        else:
            self.missing += 1
        if bag_ns >= self._last_ns:
            self.done.set()
        if self._on_sample is not None:
            self._on_sample(clock_ns, found)


def make_master_replay(bag: str | os.PathLike[str], *, timing: str, remap: Sequence[str] = (),
                       offset_ns: int = 0, rate: float = 1.0, signer: Any = None,
                       **node_kwargs: Any) -> ReplayNode | LockstepReplayNode:
    """The master side of ``teleop-ndob run --master replay:BAG``.

    ``timing='lockstep'``: a :class:`LockstepReplayNode` (sample k on ``/clock`` k);
    ``'realtime'``: a :class:`ReplayNode` of the two master topics with their recorded
    timing, the states restamped with the ROS clock (the rig's realtime nodes check stamps
    against theirs); call ``start()`` once the graph is up. Add the node to the executor.
    ``node_kwargs`` go to ``rclpy.node.Node`` (``context``, ``namespace``). With the run's
    ``signer`` every message sent is re-tagged under it (:class:`Retagger`; in realtime the
    acceleration is tagged at the ROS time it is sent).
    """
    if timing == 'lockstep':
        return LockstepReplayNode(bag, remap=remap, offset_ns=offset_ns, signer=signer,
                                  **node_kwargs)
    if timing == 'realtime':
        # The runner matches the graph itself, and a realtime rig must not be held back.
        # Play from the first master sample: a graph's bag starts with other topics (the
        # 3-D scene's, latched at t = 0), a second of nothing for the master.
        opts = ReplayOptions(rate=rate, topics=MASTER_TOPICS, remap=tuple(remap),
                             wait_for_subscribers_s=0.0, wait_for_all_acked_ms=-1,
                             start_offset_s=_first_master_offset_s(bag))
        transform = None
        if signer is not None:
            retag = Retagger(signer)

            def transform(topic: str, data: bytes, now_ns: int) -> bytes:
                if topic.lstrip('/') == tp.MASTER_STATE.name:
                    return retag.state(data)
                return retag.accel(data, now_ns)
        return ReplayNode(bag, options=opts, node_name='master_replay',
                          restamp=(tp.MASTER_STATE.name,), transform=transform,
                          **node_kwargs)
    raise ReplayError(f"timing {timing!r}: expected 'lockstep' or 'realtime'")


def _first_master_offset_s(bag: str | os.PathLike[str]) -> float:
    """Seconds from the bag's first message to its first master message."""
    with BagReader(bag) as reader:
        for msg in reader.messages([reader.resolve_topic(t) for t in MASTER_TOPICS]):
            return max(0, msg.log_time_ns - reader.start_ns) / 1e9
    return 0.0
