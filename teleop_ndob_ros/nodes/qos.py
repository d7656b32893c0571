"""``rclpy.qos.QoSProfile`` objects from the plain-data :class:`~teleop_ndob_ros.topics.Topic`.

Publishers keep ``pub_depth`` samples (the retransmit buffer of a RELIABLE writer: a recorder
that falls behind for a moment loses nothing, and the depth adds no latency); control
subscriptions keep ``sub_depth`` (1: a controller only ever wants the newest sample, so under
overload latency stays bounded instead of a queue building up). Durability is VOLATILE: a
late joiner must not act on an old state or command; only a ``latched`` topic (the realtime
start time) is TRANSIENT_LOCAL, so a node started mid-run learns it.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..topics import Topic


def qos_for(topic: Topic, *, subscriber: bool) -> QoSProfile:
    """The QoS of ``topic`` for a subscriber (``sub_depth``) or a publisher (``pub_depth``)."""
    return QoSProfile(  # type: ignore[no-untyped-call]
        history=HistoryPolicy.KEEP_LAST,
        depth=topic.sub_depth if subscriber else topic.pub_depth,
        reliability=(ReliabilityPolicy.RELIABLE if topic.reliable
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if topic.latched
                    else DurabilityPolicy.VOLATILE))


def pub_qos(topic: Topic) -> QoSProfile:
    """Publisher QoS of ``topic``."""
    return qos_for(topic, subscriber=False)


def sub_qos(topic: Topic) -> QoSProfile:
    """Subscriber QoS of ``topic``."""
    return qos_for(topic, subscriber=True)
