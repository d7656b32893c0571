"""The ``ndob`` node's observer choice at the node: every estimate topic on every sample,
the selections act, a gap restarts each observer from its own last estimate, and a
selection of an observer that does not run is refused by name."""

from __future__ import annotations

import numpy as np
import pytest
from _ros_helpers import Player, Recorder, make_node, rig_for, spinner, wait_matched
from conftest import wait_for

from teleop_ndob_ros import topics
from teleop_ndob_ros.config import write_params_file
from teleop_ndob_ros.nodes.ndob import NdobNode
from teleop_ndob_ros.params import ParamError

pytestmark = pytest.mark.ros

J = ['joint1', 'joint2']
TOPICS = ['/' + t.name for t in topics.OBSERVER_TOPICS] + [
    '/' + topics.DISTURBANCE_ESTIMATE.name]


def test_both_observers_publish_each_estimate_and_a_gap_keeps_them(ros_context, executor,
                                                                   tmp_path):
    node = make_node(NdobNode, ros_context, rig_for(), tmp_path, executor, observer='both',
                     feedback_estimate='momentum')
    player = Player(ros_context)
    rec = Recorder(ros_context, TOPICS)
    executor.add_node(player)
    executor.add_node(rec)
    player.pub(topics.SLAVE_STATE)
    player.pub(topics.CLOCK)
    wait_matched(executor, [node, player, rec])
    player.clock(node.start_ns)
    ks = [0, 1, 2, 3, 4, 200]  # 196 ms between the last two: > gap_timeout_s (50 ms)
    for i, k in enumerate(ks):
        if k == 200:  # a stamp must not be ahead of the node's clock
            player.clock(node.stamp_of(k))
            wait_for(lambda: node.clock_k == 200, 5.0, what='the clock',
                     spin=spinner(executor))
        player.joint_state(topics.SLAVE_STATE, node.stamp_of(k), J,
                           [0.01 * i, 1.5], [0.5, -0.2 * i], [10.0, 40.0 + i])
        wait_for(lambda i=i: all(len(rec.rec[t]) == i + 1 for t in TOPICS), 5.0,
                 what=f'the estimates of sample {k}', spin=spinner(executor))
    eff = {t: rec.series(t, 2) for t in TOPICS}
    ndob, mom = eff['/ndob/estimates/ndob'], eff['/ndob/estimates/momentum']
    np.testing.assert_array_equal(eff['/ndob/disturbance_estimate'], ndob)  # used: NDOB
    np.testing.assert_array_equal(eff['/ndob/feedback_estimate'], mom)  # felt: momentum
    assert np.max(np.abs(ndob[1:5] - mom[1:5])) > 0.0  # two observers (paper L != K_O I)
    assert node.resets == 1
    np.testing.assert_array_equal(ndob[-1], ndob[-2])  # each restarted from its own last
    np.testing.assert_array_equal(mom[-1], mom[-2])


@pytest.mark.parametrize('overrides,match', [
    ({'observer': 'kalman'}, 'observer'),
    ({'estimate_used': 'momentum'}, "estimate_used = 'momentum': expected one of the "
                                    "observers that run with observer = 'ndob'"),
    ({'observer': 'momentum', 'feedback_estimate': 'ndob'}, "feedback_estimate = 'ndob'"),
    ({'momentum_gain': 0.0}, 'momentum_gain'),
])
def test_a_selection_of_an_observer_that_does_not_run_is_refused(ros_context, tmp_path,
                                                                 overrides, match):
    from rclpy.parameter import Parameter

    f = write_params_file(rig_for(), tmp_path / 'p.yaml')
    with pytest.raises(ParamError, match=match):
        NdobNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(f)],
                 parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
