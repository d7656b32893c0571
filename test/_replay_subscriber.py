"""A subscriber in its own process, as a user's would be: reliable, KEEP_LAST 1000, raw
JointState on the topics of argv. Prints ``ready`` once its node exists (not matched: that is
the player's job); on a line on stdin, it prints one JSON line ``{topic: [stamp_ns, ...]}``
and exits 0. It stays until then, so the player can see it acknowledge everything.

Run as ``python test/_replay_subscriber.py [--keep-all] TOPIC ...`` with ``ROS_DOMAIN_ID``
set; ``--keep-all`` makes it KEEP_ALL (a reader that never drops: DDS flow control).
"""

from __future__ import annotations

import json
import struct
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

_STAMP = struct.Struct('<iI')


class Subscriber(Node):
    def __init__(self, topics: list[str], *, keep_all: bool) -> None:
        super().__init__('replay_listener', start_parameter_services=False)
        self.stamps: dict[str, list[int]] = {t: [] for t in topics}
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
                         depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for t in topics:
            self.create_subscription(JointState, t, lambda d, t=t: self._on(t, d), qos,
                                     raw=True)

    def _on(self, topic: str, data: bytes) -> None:
        sec, nsec = _STAMP.unpack_from(data, 4)
        self.stamps[topic].append(sec * 1_000_000_000 + nsec)


def main() -> int:
    keep_all = '--keep-all' in sys.argv
    topics = [a for a in sys.argv[1:] if a != '--keep-all']
    rclpy.init()
    node = Subscriber(topics, keep_all=keep_all)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    told = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), told.set()), daemon=True).start()
    print('ready', flush=True)
    try:
        while not told.is_set():
            executor.spin_once(timeout_sec=0.05)
        while True:  # take what is queued (KEEP_ALL may hold much), then stop
            before = sum(len(s) for s in node.stamps.values())
            for _ in range(50):
                executor.spin_once(timeout_sec=0.01)
            if sum(len(s) for s in node.stamps.values()) == before:
                break
        print(json.dumps(node.stamps), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
