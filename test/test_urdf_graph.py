"""The ROS graph with a 6-joint URDF arm: the lockstep graph equals the offline loop for the
UR5 scenario (multi-process and single-process), and ``--slave external`` drives a stand-in
6-joint driver that publishes its joints in reversed order. Nothing in the nodes assumes two
joints: the joint names, message lengths and gains come from the robot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _standin_driver import standin_driver

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import load_rig, write_params_file
from teleop_ndob_ros.core.simulation import SimResult, simulate_discrete
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros

DURATION_S = 0.5  # 501 lockstep samples of the ur5_payload scenario
TOL_RAD = 1e-9
UR5_JOINTS = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
              'wrist_2_joint', 'wrist_3_joint')


def _rig(**common: Any) -> Any:
    return load_rig(None, 'ur5_payload', {'common': {'duration_s': DURATION_S,
                                                     't_from_s': 0.1, **common}})


@pytest.fixture(scope='module')
def offline() -> SimResult:
    return simulate_discrete(loop_setup(_rig()))


def _check_against_offline(bag: Path, res: SimResult) -> None:
    n = len(res.t)
    with BagReader(bag) as r:
        assert not r.incomplete
        for topic, want, names in (
                ('master/joint_states', res.q_m, tuple('master_' + j for j in UR5_JOINTS)),
                ('slave/joint_states', res.q, UR5_JOINTS)):
            s = r.joint_states(topic)
            assert s.names == names, topic
            assert s.position.shape == (n, 6), topic
            err = float(np.max(np.abs(s.position - want)))
            assert err <= TOL_RAD, f'{topic}: max |dq| = {err:.3e} rad'
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        assert cmd.shape == (n, 6)
        np.testing.assert_allclose(cmd, res.tau, rtol=0, atol=1e-6)
        force = r.float64_arrays(topics.HUMAN_FORCE.name).data
        assert force.shape == (n, 3)  # the task-space force at tool0, xyz
        # the motion is not trivial: the check above would pass for an arm at rest
        assert float(np.ptp(res.q[:, 1])) > 1e-3


def test_ur5_multi_process_lockstep_equals_offline(offline: SimResult, tmp_path: Path,
                                                   domain_id: int) -> None:
    bag = tmp_path / 'multi'
    res = run_graph(_rig(), domain_id=domain_id, record_dir=bag, quiet=True)
    assert res.ok, res.error
    assert res.steps == len(offline.t)
    assert all(rc == 0 for rc in res.node_exit_codes.values()), res.node_exit_codes
    _check_against_offline(bag, offline)


def test_ur5_single_process_lockstep_equals_offline(offline: SimResult, tmp_path: Path,
                                                    domain_id: int) -> None:
    bag = tmp_path / 'single'
    res = run_graph(_rig(), single_process=True, domain_id=domain_id, record_dir=bag,
                    quiet=True)
    assert res.ok, res.error
    _check_against_offline(bag, offline)


def test_external_six_joint_driver_in_reversed_joint_order(tmp_path: Path,
                                                           domain_id: int) -> None:
    rig = _rig(duration_s=0.3)
    assert rig.common.joints == UR5_JOINTS
    bag = tmp_path / 'ext'
    with standin_driver(rig, tmp_path, domain_id) as driver:
        res = run_graph(rig, slave='external', domain_id=domain_id, record_dir=bag,
                        quiet=True)
    assert res.ok, res.error
    assert 'slave_sim' not in res.node_exit_codes
    n = round(0.3 * rig.common.rate_hz) + 1
    assert res.steps == n
    assert driver['returncode'] == 0
    assert f'commands {n}' in driver['stdout']
    with BagReader(bag) as r:
        s = r.joint_states('slave/joint_states')
        assert s.names == UR5_JOINTS[::-1]
        assert s.position.shape == (n, 6)
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        assert cmd.shape == (n, 6)
        m = r.joint_states('master/joint_states')
    # The master started where the driver's arm is (matched by name, not by position):
    # the driver's q0 is 1 rad on its second joint in `joints` order, the shoulder lift.
    want = np.zeros(6)
    want[1] = 1.0
    np.testing.assert_allclose(m.position[0], want, atol=1e-12)
    # The commands are in `joints` order: the driver applied them to the joints named so,
    # and its state (reversed on the wire) reads back through the rig by name.
    q_by_name = s.position[:, ::-1]
    assert float(np.max(np.abs(q_by_name[0] - want))) < 1e-12


@pytest.mark.parametrize(('key', 'value', 'match'), [
    ('robot.joints', ['shoulder_pan_joint', 'elbow_joynt'],
     r"slave_sim\.robot\.joints: .*joint 'elbow_joynt' is not in the URDF"),
    ('robot.ee_frame', 'hand', r"slave_sim\.robot\.ee_frame: .*'hand' is not a frame"),
    ('joints', ['joint1', 'joint2'], r'slave_sim\.joints: expected 6 values \(one per joint '
                                     r"of \['shoulder_pan_joint'"),
    ('q0_rad', [0.0, 1.0], r'slave_sim\.q0_rad: expected 6 values'),
])
def test_a_node_names_the_key_of_a_bad_robot_value(ros_context: Any, tmp_path: Path,
                                                   key: str, value: Any, match: str) -> None:
    # A params file written by hand (not through config) reaches the node as it is: the node
    # loads its robot itself and names the key, before it publishes anything.
    from rclpy.parameter import Parameter

    from teleop_ndob_ros.nodes.slave_sim import SlaveSimNode
    from teleop_ndob_ros.params import ParamError

    f = write_params_file(_rig(), tmp_path / 'p.yaml')
    with pytest.raises(ParamError, match=match):
        SlaveSimNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(f)],
                     parameter_overrides=[Parameter(key, value=value)])


def test_the_example_driver_simulates_a_urdf_arm(ros_context: Any) -> None:
    # teleop-ndob-example-driver -p robot_example:=ur5: six joints named by the URDF, reversed
    # on the wire, a 6-vector command applied (saturated at the effort limits), a 2-vector
    # ignored; driven here by its own timer callback, without DDS.
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray

    from teleop_ndob_ros.drivers.example_driver import ExampleSlaveDriver

    node = ExampleSlaveDriver(context=ros_context, parameter_overrides=[
        Parameter('robot_example', value='ur5'), Parameter('command_timeout_s', value=60.0)])
    try:
        sent: list[Any] = []
        node.pub.publish = sent.append  # type: ignore[method-assign]
        assert node.joints == list(UR5_JOINTS) and node.state_names == list(UR5_JOINTS[::-1])
        node._on_timer()
        node._on_command(Float64MultiArray(data=[1.0, 2.0]))
        assert node.ignored == 1 and node.command is None
        node._on_command(Float64MultiArray(data=[0.0, 500.0, 0.0, 0.0, 0.0, 0.0]))
        node._on_timer()
        assert len(sent) == 2 and list(sent[-1].name) == list(UR5_JOINTS[::-1])
        assert len(sent[-1].position) == 6
        np.testing.assert_array_equal(node.tau, [0.0, 150.0, 0.0, 0.0, 0.0, 0.0])  # effort
    finally:
        node.destroy_node()
