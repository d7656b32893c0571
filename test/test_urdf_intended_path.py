"""The operator's intended path in task space for a URDF arm (``CirclePath``): the circle is
the master's own forward kinematics from its start, and the operator's impedance pulls the
UR5 leader's hand along it, closer in proportion to the hand's stiffness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.bilateral import FeedbackSetup
from teleop_ndob_ros.core.errors import OutOfRangeError
from teleop_ndob_ros.core.human import CirclePath, HumanArmParams
from teleop_ndob_ros.core.profiles import Constant
from teleop_ndob_ros.core.simulation import LoopSetup, simulate_discrete
from teleop_ndob_ros.scenario import loop_setup

pytest.importorskip('pinocchio')

CIRCLE = CirclePath(radius_m=0.05, period_s=10.0)


@pytest.fixture(scope='module')
def ur5() -> LoopSetup:
    return loop_setup(load_rig(None, 'ur5_payload', {'common': {'duration_s': 4.0}}))


def test_the_circle_starts_at_the_hand_and_keeps_its_radius(ur5: LoopSetup) -> None:
    path = CIRCLE.build(ur5.master, ur5.q0_master, ur5.grid)
    x0 = ur5.master.forward_kinematics(ur5.q0_master)  # Pinocchio (UrdfArm)
    np.testing.assert_array_equal(path.x[0], x0)
    centre = x0 - np.array([CIRCLE.radius_m, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(path.x - centre, axis=1), CIRCLE.radius_m,
                               rtol=0, atol=1e-12)
    # ẋ_d is the derivative of x_d: central differences agree to O(h²)
    h = ur5.grid.h_s
    np.testing.assert_allclose((path.x[2:] - path.x[:-2]) / (2 * h), path.xd[1:-1], rtol=0,
                               atol=1e-6)
    with pytest.raises(OutOfRangeError, match='axes'):
        CirclePath(axes=(0, 5)).build(ur5.master, ur5.q0_master, ur5.grid)


def test_the_impedance_pulls_the_ur5_hand_along_the_circle(ur5: LoopSetup) -> None:
    """No feed-forward force, no feedback: the hand moves only because the impedance pulls
    it toward the circle. The leader's load (its inertia and the hand's damping of its
    joints) needs a force set by the motion, not by K_h, so the path error is that force
    over K_h: four times stiffer, about a quarter of the error."""
    errors = []
    for K_h in (300.0, 1200.0):
        setup = dataclasses.replace(
            ur5, human_force=Constant(np.zeros(3)),
            feedback=FeedbackSetup(gain=0.0, intended=CIRCLE,
                                   human=HumanArmParams(stiffness_N_per_m=K_h)))
        res = simulate_discrete(setup)
        path = CIRCLE.build(ur5.master, ur5.q0_master, ur5.grid)
        x = np.array([ur5.master.forward_kinematics(q) for q in res.q_m])
        errors.append(float(np.max(np.linalg.norm(x - path.x, axis=1))))
        assert np.ptp(x[:, 1]) > CIRCLE.radius_m  # it moved along the circle
    assert errors[0] < CIRCLE.radius_m / 4, errors
    assert 3.0 < errors[0] / errors[1] < 5.0, errors


@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_the_flags_set_the_rigs_intended_circle_for_simulate_and_run(command: str) -> None:
    """One definition of ``--intended-path --circle-radius --circle-period``: both commands
    put them in ``human_force`` (so the graph's node and the offline loop read the same), and
    a URDF rig keeps them (and the hand's impedance) through its robot resolution."""
    from teleop_ndob_ros.cli.app import build_parser
    from teleop_ndob_ros.cli.options import rig_from_args

    args = build_parser().parse_args([
        command, '--scenario', 'ur5_payload', '--duration', '1', '--feedback-gain', '0.05',
        '--intended-path', 'circle', '--circle-radius', '0.05', '--circle-period', '4'])
    rig = rig_from_args(args)
    assert rig.human_force.intended_path == 'circle'
    setup = loop_setup(rig)
    assert setup.feedback is not None
    assert setup.feedback.intended == CirclePath(radius_m=0.05, period_s=4.0)
    hand = load_rig(None, 'ur5_payload', {'human_force': {'hand.stiffness_N_per_m': 900.0}})
    assert hand.human_force.hand.stiffness_N_per_m == 900.0


@pytest.mark.parametrize(('argv', 'match'), [
    (['--intended-path', 'circle'], 'expected --feedback-gain too'),
    (['--feedback-gain', '0', '--circle-radius', '0.05'], 'expected --intended-path circle'),
])
def test_an_intended_circle_flag_that_would_do_nothing_is_refused(argv: list[str],
                                                                  match: str) -> None:
    from teleop_ndob_ros.cli.app import build_parser
    from teleop_ndob_ros.cli.errors import CliError
    from teleop_ndob_ros.cli.options import rig_from_args

    args = build_parser().parse_args(['simulate', '--scenario', 'ur5_payload', *argv])
    with pytest.raises(CliError, match=match):
        rig_from_args(args)
