"""Gains that cannot break the loop (issue 16.8): L, p1 and p2 are bounded by what the sample
rate supports, with the same rule offline (config loading, ``simulate``), at node start and
on live updates; an accepted live L keeps d̂ continuous."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from _ros_helpers import rig_for
from rclpy.parameter import Parameter

from teleop_ndob_ros.config import ConfigError, load_rig
from teleop_ndob_ros.core.errors import SamplingError
from teleop_ndob_ros.core.ndob import NonlinearDisturbanceObserver, validate_observer_gain
from teleop_ndob_ros.core.ttc import validate_tracking_gains
from teleop_ndob_ros.core.validation import MAX_POLE_TIMES_PERIOD
from teleop_ndob_ros.params import ParamError
from teleop_ndob_ros.scenario import arm, matrix

H = 1e-3  # the paper's 1 kHz
EYE = np.eye(2)


def test_an_observer_pole_too_fast_for_the_rate_is_refused_with_the_reason() -> None:
    with pytest.raises(SamplingError, match=r'too fast for the sample rate 1000 Hz: '
                       r'\|λ\| h = 1000 > 1.*at least 1e\+06 Hz'):
        validate_observer_gain(1e6 * EYE, 2, H)
    validate_observer_gain(1e6 * EYE, 2)  # Hurwitz: without a rate, nothing to hold it to
    validate_observer_gain(1e6 * EYE, 2, 1e-6)  # |λ| h = 1 at 1 MHz: on the bound
    # the paper's L (eigenvalues 5 ± 8.66i, |λ| = 10) at 1 kHz, and the bound is |λ| h
    validate_observer_gain(matrix(rig_for().ndob.L), 2, H)
    lam = MAX_POLE_TIMES_PERIOD / H
    validate_observer_gain(lam * EYE, 2, H)
    with pytest.raises(SamplingError):
        validate_observer_gain(1.01 * lam * EYE, 2, H)


def test_tracking_gains_are_bounded_by_the_rate_too() -> None:
    # p1 = 400 I, p2 = 40000 I (the probe's "extreme but Hurwitz"): poles -200, -200
    validate_tracking_gains(400 * EYE, 40000 * EYE, 2, H)
    with pytest.raises(SamplingError, match=r'A = \[\[0, I\], \[-p2, -p1\]\].*too fast'):
        validate_tracking_gains(1e5 * EYE, 1e5 * EYE, 2, H)  # a pole at ~ -1e5


def _config_with(tmp_path: Path, **ndob: object) -> Path:
    root = Path(__file__).resolve().parent.parent
    data = yaml.safe_load((root / 'config' / 'teleop.yaml').read_text())
    data['ndob']['ros__parameters'].update(ndob)
    out = tmp_path / 'cfg.yaml'
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def test_offline_an_L_of_1e8_is_refused_with_exit_2(tmp_path: Path) -> None:
    cfg = _config_with(tmp_path, L=[1e8, 0.0, 0.0, 1e8])
    with pytest.raises(ConfigError, match='too fast for the sample rate'):
        load_rig(cfg, 'paper')
    p = subprocess.run([sys.executable, '-m', 'teleop_ndob_ros.cli', 'simulate', '--config',
                        str(cfg), '--duration', '0.1'], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and 'ndob.L' in lines[0] and 'too fast' in lines[0], p.stderr


def test_an_accepted_live_L_keeps_the_estimate_continuous() -> None:
    """Two observers fed the same samples; one is retuned to 2 L at sample K with
    ``set_gain`` (δ re-based), a control only has its gain replaced. The retuned estimate
    goes on from where it was (it differs from the never-retuned one by the slow
    convergence term only); the control jumps by (L' - L) M q̇."""
    rig = rig_for()
    model, L = arm(rig.ndob.nominal), matrix(rig.ndob.L)
    ref, tuned, naive = (NonlinearDisturbanceObserver(model, L) for _ in range(3))
    t = np.arange(40) * H
    q = np.stack([0.1 * np.sin(3 * t), 1.4 + 0.2 * np.cos(3 * t)], axis=1)
    qd = np.stack([0.3 * np.cos(3 * t), -0.6 * np.sin(3 * t)], axis=1)
    tau = np.array([5.0, 20.0])
    K = 20
    d = {id(o): [o.reset(q[0], qd[0])] for o in (ref, tuned, naive)}
    for k in range(1, len(t)):
        if k == K + 1:
            tuned.set_gain(2 * L, q[K], qd[K], h_s=H)
            naive.L = 2 * L
        for o in (ref, tuned, naive):
            d[id(o)].append(o.update(q[k], qd[k], tau, H))
    step_ref = np.linalg.norm(d[id(ref)][K + 1] - d[id(ref)][K])
    step_tuned = np.linalg.norm(d[id(tuned)][K + 1] - d[id(tuned)][K])
    step_naive = np.linalg.norm(d[id(naive)][K + 1] - d[id(naive)][K])
    assert step_tuned <= 3 * step_ref + 1e-9  # a step like any other
    assert step_naive > 100 * step_tuned      # what not re-basing δ does
    # a refused gain changes nothing
    before = tuned.L.copy()
    with pytest.raises(SamplingError):
        tuned.set_gain(1e6 * EYE, q[-1], qd[-1], h_s=H)
    assert np.array_equal(tuned.L, before)


@pytest.mark.ros
def test_a_live_L_of_1e6_is_refused_with_a_reason_and_at_start(ros_context, executor,
                                                               tmp_path) -> None:
    from _ros_helpers import make_node

    from teleop_ndob_ros.config import write_params_file
    from teleop_ndob_ros.nodes.ndob import NdobNode
    from teleop_ndob_ros.nodes.ttc import TtcNode

    rig = rig_for()
    node = make_node(NdobNode, ros_context, rig, tmp_path, executor)
    res = node.set_parameters([Parameter('L', value=[1e6, 0.0, 0.0, 1e6])])[0]
    assert not res.successful and 'too fast for the sample rate 1000 Hz' in res.reason
    assert list(node.get_parameter('L').value) == list(rig.ndob.L)
    ttc = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    res = ttc.set_parameters([Parameter('p1', value=[1e5, 0.0, 0.0, 1e5]),
                              Parameter('p2', value=[1e5, 0.0, 0.0, 1e5])])[0]
    assert not res.successful and 'too fast' in res.reason
    f = write_params_file(rig, tmp_path / 'start.yaml')
    with pytest.raises(ParamError, match='too fast for the sample rate'):
        NdobNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(f)],
                 parameter_overrides=[Parameter('L', value=[1e6, 0.0, 0.0, 1e6])])
