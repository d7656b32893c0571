"""The feedback's slave→master path over the link (core/bilateral.py, docs/bilateral.md):
a lost ``d̂`` leaves the last value held, the fates are the seeded link model's; the CLI and
the YAML put the feedback on the rig's link (same settings, its own draws) or on the
loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from teleop_ndob_ros import cli
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.bilateral import BilateralMaster, FeedbackSetup
from teleop_ndob_ros.core.grid import SampleGrid
from teleop_ndob_ros.core.link import LinkModel, LinkSettings
from teleop_ndob_ros.params import ParamError
from teleop_ndob_ros.scenario import loop_setup


def test_a_lost_estimate_holds_the_last_one_that_arrived() -> None:
    grid = SampleGrid.of(1000.0, 0.5)
    link = LinkSettings(delay_s=0.003, loss_prob=0.3)
    bil = BilateralMaster(FeedbackSetup(gain=2.0, link=link, link_seed=7), None, 1, grid,
                          keep_log=False)
    # the same seed's fates, drawn apart: sample k is read at k + 3, or lost
    model = LinkModel(link, 7)
    arrives = {}
    for k in range(grid.steps):
        tr = model.transit(k * grid.period_ns)
        if tr.arrival_ns is not None:
            arrives[(tr.arrival_ns + grid.period_ns - 1) // grid.period_ns] = k
    assert 0.2 < 1 - len(arrives) / grid.steps < 0.4
    held, holds = 0.0, 0
    for k in range(grid.steps):
        tau = bil.feedback(k, (0.0, 0.0), (0.0, 0.0), (float(k + 1),))  # d̂_k = k + 1
        if k in arrives:
            held = 2.0 * (arrives[k] + 1)  # K_f d̂ of the packet that arrived now
        else:
            holds += 1
        assert tau[0] == held, k
    assert holds > 0.2 * grid.steps  # losses were held, not zeroed


def test_the_rigs_link_carries_the_feedback_back_with_its_own_draws() -> None:
    link = {'enabled': True, 'delay_ms': 5.0, 'jitter': 'uniform', 'jitter_ms': 2.0,
            'loss_pct': 10.0, 'seed': 11}
    rig = load_rig(None, 'paper', {'link': link, 'master_sim': {
        'feedback.enabled': True, 'feedback.gain': 0.3}})
    fb = loop_setup(rig).feedback
    assert fb is not None and fb.link is not None and fb.link_seed == 12
    assert (fb.link.delay_s, fb.link.jitter_s, fb.link.loss_prob) == (0.005, 0.002, 0.1)
    loop = load_rig(None, 'paper', {'link': link, 'master_sim': {
        'feedback.enabled': True, 'feedback.gain': 0.3, 'feedback.over_link': False}})
    assert loop_setup(loop).feedback.link is None  # type: ignore[union-attr]
    with pytest.raises(ParamError, match=r'feedback\.delay_steps = 4'):
        loop_setup(load_rig(None, 'paper', {'link': link, 'master_sim': {
            'feedback.enabled': True, 'feedback.gain': 0.3, 'feedback.delay_steps': 4}}))


def _simulate(capsys: pytest.CaptureFixture[str], *flags: str) -> dict[str, object]:
    rc = cli.main(['simulate', '--duration', '1', '--t-from', '0.5', '--feedback-gain', '0.4',
                   '--tdpa', 'two_port', '--master-delay-steps', '20', '--master-loss', '0.1',
                   '--seed', '2', '--json', *flags])
    out, _ = capsys.readouterr()
    assert rc == 0
    m = json.loads(out)
    return m[0] if isinstance(m, list) else m  # type: ignore[no-any-return]


def test_simulate_sends_the_feedback_over_the_master_link_unless_loopback(
        capsys: pytest.CaptureFixture[str]) -> None:
    over = _simulate(capsys)
    back = _simulate(capsys, '--feedback-loopback')
    # the same master link's fates both times; d̂ arrives 20 samples late (lossy) or at once
    for key in ('sent', 'delivered', 'loss_pct', 'delay_ms_max'):
        assert over['link'][key] == back['link'][key], key  # type: ignore[index]
    a = np.array(over['transparency']['felt_rms_error_Nm'])  # type: ignore[index]
    b = np.array(back['transparency']['felt_rms_error_Nm'])  # type: ignore[index]
    assert np.max(np.abs(a - b)) > 0.1  # the felt torque came over another path


def test_a_feedback_delay_on_the_link_is_refused_naming_both(
        capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(['simulate', '--duration', '1', '--feedback-gain', '0.4',
                   '--feedback-delay-steps', '3', '--master-delay-steps', '5'])
    _, err = capsys.readouterr()
    assert rc != 0 and 'feedback.delay_steps = 3' in err and '--feedback-loopback' in err
