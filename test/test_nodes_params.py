"""Parameters on the nodes: descriptors, clear errors for bad values, live retuning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _ros_helpers import Player, Recorder, make_node, rig_for, spinner, wait_matched
from conftest import wait_for
from rclpy.parameter import Parameter

from teleop_ndob_ros import topics
from teleop_ndob_ros.core.errors import CoreError
from teleop_ndob_ros.nodes.ndob import NdobNode
from teleop_ndob_ros.nodes.ttc import TtcNode
from teleop_ndob_ros.params import ParamError

pytestmark = pytest.mark.ros

J = ['joint1', 'joint2']


def test_descriptors_carry_description_bounds_and_read_only(ros_context, executor, tmp_path):
    node = make_node(NdobNode, ros_context, rig_for(), tmp_path, executor)
    d = node.describe_parameter('rate_hz')
    assert d.read_only and 'rate' in d.description
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (
        1.0, 20000.0)
    L = node.describe_parameter('L')
    assert not L.read_only and 'exactly 4 values' in L.additional_constraints
    assert 'live' in L.additional_constraints
    assert "one of ['lockstep', 'realtime']" in node.describe_parameter(
        'timing').additional_constraints
    assert node.describe_parameter('nominal.payload_kg').floating_point_range
    res = node.set_parameters([Parameter('rate_hz', value=500.0)])[0]
    assert not res.successful and node.common.rate_hz == 1000.0


@pytest.mark.parametrize('key,value,match', [
    ('rate_hz', 0.5, 'rate_hz'),
    ('rate_hz', 'fast', 'rate_hz'),
    ('timing', 'sometimes', r"timing: expected one of \['lockstep', 'realtime'\]"),
    ('joints', ['only_one'], 'joints: expected 2 values'),
    ('max_estimate_Nm', -1.0, 'max_estimate_Nm'),
    ('L', [0.0, 1.0, 100.0, 10.0], 'Hurwitz'),
])
def test_a_bad_parameter_gives_one_clear_error(ros_context, tmp_path, key, value, match):
    from teleop_ndob_ros.config import write_params_file

    f = write_params_file(rig_for(), tmp_path / 'p.yaml')
    with pytest.raises((ParamError, CoreError), match=match):
        NdobNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(f)],
                 parameter_overrides=[Parameter(key, value=value)])


def _feed_ndob(ros_context, executor, tmp_path, n_samples=5):
    rig = rig_for()
    node = make_node(NdobNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context)
    rec = Recorder(ros_context, ['/ndob/disturbance_estimate'])
    executor.add_node(player)
    executor.add_node(rec)
    player.pub(topics.SLAVE_STATE)
    wait_matched(executor, [node, player, rec])
    for k in range(n_samples):
        player.joint_state(topics.SLAVE_STATE, node.stamp_of(k), J,
                           [0.01 * k, 1.5], [0.5, -0.2 * k], [10.0, 40.0])
        wait_for(lambda k=k: len(rec.rec['/ndob/disturbance_estimate']) == k + 1, 5.0,
                 what=f'estimate {k}', spin=spinner(executor))
    return node, player, rec


def test_live_L_accepted_without_a_jump_and_invalid_rejected(ros_context, executor, tmp_path):
    node, player, rec = _feed_ndob(ros_context, executor, tmp_path)
    obs = node.observer.members['ndob']  # the NDOB of the node's ObserverSet
    d_before = node.d_hat.copy()
    new_L = [0.0, -2.0, 200.0, 20.0]
    res = node.set_parameters([Parameter('L', value=new_L)])[0]
    assert res.successful, res.reason
    assert np.array_equal(obs.L, np.reshape(new_L, (2, 2)))
    assert list(node.get_parameter('L').value) == new_L
    # δ re-based: the estimate at the latest sample is unchanged by the new gain.
    assert np.allclose(obs.estimate(obs.delta, node._q, node._qd), d_before, rtol=0,
                       atol=1e-12)
    for bad, match in [([0.0, 1.0, 100.0, 10.0], 'Hurwitz'),
                       ([1.0, 0.0, 1.0], 'expected a 2x2 matrix'),
                       ([math.nan, -1.0, 100.0, 10.0], 'finite')]:
        res = node.set_parameters([Parameter('L', value=bad)])[0]
        assert not res.successful and match in res.reason, res.reason
        assert list(node.get_parameter('L').value) == new_L
        assert np.array_equal(obs.L, np.reshape(new_L, (2, 2)))
    player.joint_state(topics.SLAVE_STATE, node.stamp_of(5), J, [0.05, 1.5], [0.5, -1.0],
                       [10.0, 40.0])
    wait_for(lambda: len(rec.rec['/ndob/disturbance_estimate']) == 6, 5.0,
             what='the estimate after the retune', spin=spinner(executor))
    assert np.isfinite(node.d_hat).all()


def test_live_p1_p2_retune(ros_context, executor, tmp_path):
    node = make_node(TtcNode, ros_context, rig_for(), tmp_path, executor)
    res = node.set_parameters([Parameter('p1', value=[20.0, 0.0, 0.0, 20.0]),
                               Parameter('p2', value=[50.0, 0.0, 0.0, 50.0])])
    assert all(r.successful for r in res)
    assert np.array_equal(node.controller.p1, 20 * np.eye(2))
    assert np.array_equal(node.controller.p2, 50 * np.eye(2))
    for name, bad, match in [('p2', [-1.0, 0.0, 0.0, -1.0], 'Hurwitz'),
                             ('p1', [1.0, 2.0], 'expected a 2x2 matrix'),
                             ('p1', [math.inf, 0.0, 0.0, 1.0], 'finite')]:
        r = node.set_parameters([Parameter(name, value=bad)])[0]
        assert not r.successful and match in r.reason, r.reason
    assert np.array_equal(node.controller.p1, 20 * np.eye(2))
    assert np.array_equal(node.controller.p2, 50 * np.eye(2))
    assert list(node.get_parameter('p2').value) == [50.0, 0.0, 0.0, 50.0]


def test_a_live_update_reaches_the_params_only_once_accepted(ros_context, executor, tmp_path):
    """Validated in the on-set callback, applied in the post-set one: a rejected value
    leaves the parameter, the controller and ``node.params`` as they were; an accepted one
    reaches all three."""
    node = make_node(TtcNode, ros_context, rig_for(), tmp_path, executor)
    before = tuple(node.params.p1)
    r = node.set_parameters([Parameter('p1', value=[-1.0, 0.0, 0.0, -1.0])])[0]
    assert not r.successful and 'Hurwitz' in r.reason, r.reason
    assert tuple(node.params.p1) == before
    assert tuple(node.get_parameter('p1').value) == before
    assert np.array_equal(node.controller.p1, np.reshape(before, (2, 2)))
    r = node.set_parameters([Parameter('p1', value=[20.0, 0.0, 0.0, 20.0])])[0]
    assert r.successful, r.reason
    assert tuple(node.params.p1) == (20.0, 0.0, 0.0, 20.0)
    assert np.array_equal(node.controller.p1, 20 * np.eye(2))
