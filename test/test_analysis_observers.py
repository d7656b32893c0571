"""Both observers in ``metrics BAG`` and Figure 4, and the impedance the operator perceives:
the fit itself, and the known case of a joint spring environment (K_f K_e at low
frequency)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from _core_helpers import paper_setup

from teleop_ndob_ros import cli
from teleop_ndob_ros.analysis.align import aligned_run
from teleop_ndob_ros.analysis.bilateral import impedance_metrics
from teleop_ndob_ros.analysis.plots import Runs, figure_4
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.core.bilateral import FeedbackSetup, JointSpring
from teleop_ndob_ros.core.metrics import impedance_fit
from teleop_ndob_ros.core.profiles import Sinusoid
from teleop_ndob_ros.core.simulation import simulate_discrete

RUN = ['--scenario', 'paper_short', '--duration', '2', '--t-from', '0.5']


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert cli.main(argv) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def test_metrics_of_a_both_observer_bag_equal_simulate_and_figure_4_draws_both(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'both'
    sim = _cli(['simulate', *RUN, '--observer', 'both', '--json', '--record', str(bag)],
               capsys)
    got = _cli(['metrics', str(bag), '--json'], capsys)
    for key in ('estimation_ndob', 'estimation_momentum', 'impedance'):
        assert got[key] == sim[key], key  # the same floats: the same samples, one function
    ndob, mom = sim['estimation_ndob'], sim['estimation_momentum']
    assert isinstance(ndob, dict) and isinstance(mom, dict)
    assert ndob['estimation_rms'] != mom['estimation_rms']  # two observers, two errors
    assert ndob == {k: sim[k] for k in ndob}  # the NDOB is the one the TTC cancels
    with BagReader(bag) as r:
        run = aligned_run(r)
    fig = figure_4(Runs(run, None), dpi=50, t_from=0.0)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert any('NDOB' in s for s in labels) and any('momentum' in s for s in labels), labels


def test_metrics_of_a_momentum_observer_bag_name_it(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'mom'
    sim = _cli(['simulate', *RUN, '--observer', 'momentum', '--json', '--record', str(bag)],
               capsys)
    got = _cli(['metrics', str(bag), '--json'], capsys)
    assert 'estimation_ndob' not in sim and 'estimation_ndob' not in got
    assert got['estimation_momentum'] == sim['estimation_momentum']
    assert got['estimation_momentum'] == {k: sim[k] for k in got['estimation_momentum']}


def test_impedance_fit_recovers_a_known_spring_damper_mass() -> None:
    t = np.arange(0.0, 20.0, 1e-3)
    # two frequencies per joint: with one, q̈ = -ω² q and K, M cannot be told apart
    w = np.array([[1.1, 2.9], [0.7, 1.9]])
    a = np.array([[0.3, 0.05], [0.2, 0.04]])
    q = np.stack([(a[j] * np.sin(w[j] * t[:, None])).sum(1) for j in range(2)], axis=1)
    qd = np.stack([(a[j] * w[j] * np.cos(w[j] * t[:, None])).sum(1) for j in range(2)], axis=1)
    qdd = np.stack([-(a[j] * w[j]**2 * np.sin(w[j] * t[:, None])).sum(1) for j in range(2)],
                   axis=1)
    K = np.array([[12.0, 2.0], [-1.0, 7.0]])
    B = np.array([[0.5, 0.0], [0.1, 0.3]])
    M = np.array([[0.02, 0.0], [0.0, 0.01]])
    f = np.array([1.0, -2.0]) - q @ K.T - qd @ B.T - qdd @ M.T
    m = impedance_fit(f, q, qd, qdd, t=t, t_from_s=0.0)
    np.testing.assert_allclose(m['stiffness_Nm_per_rad'], K, atol=1e-8)
    np.testing.assert_allclose(m['damping_Nms_per_rad'], B, atol=1e-8)
    np.testing.assert_allclose(m['inertia_kgm2'], M, atol=1e-8)
    np.testing.assert_allclose(m['offset_Nm'], [1.0, -2.0], atol=1e-8)
    assert min(m['r2']) > 1.0 - 1e-12
    with pytest.raises(ValueError, match='at least'):
        impedance_fit(f, q, qd, t=t, t_from_s=19.9999)


def test_a_joint_spring_is_perceived_as_K_f_K_e() -> None:
    """Environment ``d = -K_e (q - q_c)`` on the slave; the operator moves the master slowly
    (ω = 0.5 rad/s); feedback ``K_f``; the momentum observer (a first-order lag
    ``1/(1 + s/K_O)``) in the loop. At low frequency the operator feels a spring
    ``K_f K_e``. What moves the fit off it, from the physics:

    * the spring acts on the slave's ``q``, the fit sees the master's: with ``e = q - q_m``,
      ``d = -K_e (q_m - q_c) - K_e e``, so the fit of ``d`` against master motion is exactly
      ``K_e (I - K[e])`` (``K[e]``: the stiffness fit of ``e`` itself). This is computed
      from the run, and asserted small (< 10 %: the slave follows);
    * the observer's lag: ``|1 - 1/(1 + jω/K_O)| ≤ ω/K_O`` of the estimate (5 %), split
      between stiffness and damping;
    * the master's inertia, which a slow motion shows as a stiffness ``-M_jj ω²``, relative
      ``M_jj ω² / (K_f K_e)`` (2.4 % and 0.6 % here).

    The rendered impedance (``d̂`` sent, against master motion) is ``K_e (I - K[e])`` within
    ``ω/K_O``."""
    K_e, K_f, K_O, w = 100.0, 0.1, 10.0, 0.5
    base = paper_setup(duration_s=12.0)
    q_c = np.asarray(base.q0_slave)
    setup = dataclasses.replace(
        base, human_force=Sinusoid(np.zeros(2), [0.02, 0.02], [w, w], [np.pi / 2, 0.0]),
        disturbance=JointSpring(K_e, q_c), observer='momentum', estimate_used='momentum',
        momentum_gain=K_O, feedback=FeedbackSetup(gain=K_f))
    res = simulate_discrete(setup)
    t_from = 2.0
    imp = impedance_metrics(res, t_from_s=t_from)
    K_track = np.asarray(impedance_fit(res.q - res.q_m, res.q_m, res.qd_m, t=res.t,
                                       t_from_s=t_from)['stiffness_Nm_per_rad'])
    assert np.max(np.abs(K_track)) < 0.1, K_track
    K_env = K_e * (np.eye(2) - K_track)  # the spring as the master's motion sees it
    M = np.max([np.diag(setup.master.mass_matrix(q)) for q in res.q_m[res.t >= t_from]],
               axis=0)
    for key, want, tol in (
            ('perceived', K_f * K_env, w / K_O + M * w**2 / (K_f * K_e)),
            ('rendered', K_env, np.full(2, w / K_O))):
        K = np.asarray(imp[key]['stiffness_Nm_per_rad'])
        scale = np.diag(want)
        assert np.all(np.abs(K - want) <= (scale * tol)[:, None]), (key, K, want, tol)
        assert min(imp[key]['r2']) > 0.99
    perceived = np.diag(imp['perceived']['stiffness_Nm_per_rad'])
    np.testing.assert_allclose(perceived, K_f * K_e, rtol=0.1)  # ≈ K_f K_e, as promised
