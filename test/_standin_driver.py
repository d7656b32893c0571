"""A stand-in for a real slave driver, NOT slave_sim: its own simple plant (a damped double
integrator per joint, ``m q̈ = τ - b q̇``), speaking only the ros2_control topics
``slave/joint_states`` (joints in REVERSED order: a consumer must match by name) and
``slave/effort_controller/commands`` (in the ``joints`` order of the params file).

Lockstep, like slave_sim: the state of sample 0 on ``/clock`` k = 0, state k+1 on command k
while k+1 <= N. State 0 waits until ``slave/joint_states`` is matched with its
:data:`SUBSCRIBERS` (ndob, ttc, master_sim for its start, the recorder): a volatile sample
published before a subscriber matched is lost to it, and lockstep would wait for it forever.
Run as ``python test/_standin_driver.py PARAMS_FILE [NAN_AT]`` with ``ROS_DOMAIN_ID``
set (``NAN_AT``: the state of that sample carries a NaN position, as a faulty encoder
would); on SIGINT it prints ``commands <n>`` on stdout and exits 0. :func:`standin_driver` runs
it so for the length of a ``with`` block.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from teleop_ndob_ros import topics
from teleop_ndob_ros.config import write_params_file
from teleop_ndob_ros.nodes.qos import pub_qos, sub_qos
from teleop_ndob_ros.params import RigParams

#: subscribers of slave/joint_states in the rig: ndob, ttc, master_sim, the recorder
SUBSCRIBERS = 4
MASS_KG_M2 = 2.0
DAMPING_NMS = 5.0
_NS = 1_000_000_000


class StandinDriver(Node):
    def __init__(self, common: dict, nan_at: int | None = None, **kwargs: object) -> None:
        super().__init__('standin_driver', **kwargs)
        self.nan_at = nan_at
        self.joints = list(common.get('joints', ['joint1', 'joint2']))
        self.period_ns = round(1e9 / float(common.get('rate_hz', 1000.0)))
        self.start_ns = round(float(common.get('start_time_s', 1.0)) * 1e9)
        self.N = round(float(common.get('duration_s', 60.0)) * 1e9 / self.period_ns)
        n = len(self.joints)  # any number of joints (a 6-joint arm: test_urdf_graph.py)
        self.q = np.zeros(n)
        self.q[1:2] = 1.0
        self.qd = np.zeros(n)
        self.k: int | None = None
        self._wait: Any = None
        self.commands = 0
        self.state_pub = self.create_publisher(JointState, topics.SLAVE_STATE.name,
                                               pub_qos(topics.SLAVE_STATE))
        self.create_subscription(Float64MultiArray, topics.SLAVE_COMMAND.name,
                                 self._on_command, sub_qos(topics.SLAVE_COMMAND))
        self.create_subscription(Clock, topics.CLOCK.name, self._on_clock, raw=True,
                                 qos_profile=sub_qos(topics.CLOCK))

    def _publish(self, k: int, effort: np.ndarray) -> None:
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(self.start_ns + k * self.period_ns,
                                                           _NS)
        m.name = self.joints[::-1]
        m.position = self.q[::-1].tolist()
        if k == self.nan_at:
            m.position[0] = float('nan')
        m.velocity = self.qd[::-1].tolist()
        m.effort = effort[::-1].tolist()
        self.state_pub.publish(m)
        self.k = k

    def _on_clock(self, data: bytes) -> None:
        sec, nsec = struct.unpack_from('<iI', data, 4)
        if self.k is None and sec * _NS + nsec == self.start_ns and self._wait is None:
            self._wait = self.create_timer(0.005, self._publish_first)
            self._publish_first()

    def _publish_first(self) -> None:
        if self.k is None and self.state_pub.get_subscription_count() >= SUBSCRIBERS:
            self._publish(0, np.zeros(len(self.joints)))
        if self.k is not None and self._wait is not None:
            self._wait.cancel()

    def _on_command(self, msg: Float64MultiArray) -> None:
        self.commands += 1
        if self.k is None or self.k >= self.N:
            return
        tau = np.asarray(msg.data, dtype=float)
        h = self.period_ns / 1e9
        self.qd = self.qd + h * (tau - DAMPING_NMS * self.qd) / MASS_KG_M2  # semi-implicit
        self.q = self.q + h * self.qd
        self._publish(self.k + 1, tau)


def main(argv: list[str]) -> int:
    params = yaml.safe_load(Path(argv[1]).read_text())
    rclpy.init()
    node = StandinDriver(params['/**']['ros__parameters'],
                         nan_at=int(argv[2]) if len(argv) > 2 else None)
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f'commands {node.commands}', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


@contextmanager
def standin_driver(rig: RigParams, tmp_path: Path, domain_id: int,
                   timeout_s: float = 60.0, nan_at: int | None = None
                   ) -> Iterator[dict[str, Any]]:
    """This driver in its own process on ``domain_id`` (``rig``'s params file in
    ``tmp_path``) for the block; on leaving it gets SIGINT, and the yielded dict gets
    ``stdout`` and ``returncode``. ``nan_at``: the sample whose state has a NaN position."""
    params = write_params_file(rig, tmp_path / 'params.yaml')
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
    extra = [] if nan_at is None else [str(nan_at)]
    driver = subprocess.Popen([sys.executable, __file__, str(params), *extra], env=env,
                              stdout=subprocess.PIPE, text=True)
    out: dict[str, Any] = {}
    try:
        yield out
    finally:
        driver.send_signal(signal.SIGINT)
        out['stdout'], _ = driver.communicate(timeout=timeout_s)
        out['returncode'] = driver.returncode


if __name__ == '__main__':
    sys.exit(main(sys.argv))
