"""The nonlinear disturbance observer: gain checks, the error dynamics (16), the discrete
update and its live retuning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _core_helpers import PAPER_L, Q0, slave_arm
from numpy.testing import assert_allclose
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm

from teleop_ndob_ros.core import (
    CoreError,
    NonlinearDisturbanceObserver,
    NotFiniteError,
    NotHurwitzError,
    PaperDisturbance,
    ShapeError,
    Sinusoid,
    TwoLinkArm,
    TwoLinkParams,
    discretize,
    validate_observer_gain,
)


def r_free(q: np.ndarray) -> np.ndarray:
    """A nonzero choice of the free function r(q) of (13)."""
    return np.stack((2.0 * np.sin(q[..., 0]) + q[..., 1] ** 2, q[..., 0] * q[..., 1]), axis=-1)


def r_free_jacobian(q: np.ndarray) -> np.ndarray:
    out = np.empty(q.shape[:-1] + (2, 2))
    out[..., 0, 0] = 2.0 * np.cos(q[..., 0])
    out[..., 0, 1] = 2.0 * q[..., 1]
    out[..., 1, 0] = q[..., 1]
    out[..., 1, 1] = q[..., 0]
    return out


def general_arm() -> TwoLinkArm:
    """Friction and gravity on, so every term of (15) is exercised."""
    return TwoLinkArm(TwoLinkParams(payload_kg=30.0, friction_Nms_per_rad=(2.0, 1.0),
                                    gravity_mps2=9.81))


# -- the gain -----------------------------------------------------------------------------
def test_paper_gain_is_accepted_with_the_noted_eigenvalues() -> None:
    Lm = validate_observer_gain(PAPER_L, 2)
    eig = np.sort_complex(np.linalg.eigvals(-Lm))
    # -L has trace -10 and determinant 100: λ² + 10 λ + 100 = 0, λ = -5 ± i √75.
    assert_allclose(eig, [-5 - 1j * math.sqrt(75.0), -5 + 1j * math.sqrt(75.0)], atol=1e-12)
    assert_allclose(eig.imag, [-8.66, 8.66], atol=0.005)  # docs/equations.md's rounding
    NonlinearDisturbanceObserver(slave_arm(), PAPER_L)  # and the observer takes it
    # A flat row-major list is the ROS-parameter form of the same matrix.
    assert_allclose(validate_observer_gain(PAPER_L.reshape(-1).tolist(), 2), PAPER_L)


@pytest.mark.parametrize(('L', 'eigenvalues'), [
    (np.diag([2.0, -3.0]), r'\[-2\.0, 3\.0\]'),  # -L has eigenvalues -2 and +3
    (np.zeros((2, 2)), r'\[-?0\.0, -?0\.0\]'),  # marginal: Re = 0 is not Hurwitz
    (-PAPER_L, r'\(5(\.0)?\+8\.660254j\)'),  # -(-L) = L: eigenvalues 5 ± 8.66i
])
def test_non_hurwitz_gain_is_rejected_naming_its_eigenvalues(L: np.ndarray,
                                                             eigenvalues: str) -> None:
    with pytest.raises(NotHurwitzError, match=r'eigenvalues are .*' + eigenvalues):
        validate_observer_gain(L, 2)
    with pytest.raises(NotHurwitzError, match=eigenvalues):
        NonlinearDisturbanceObserver(slave_arm(), L)


@pytest.mark.parametrize(('L', 'error', 'match'), [
    (np.eye(3), ShapeError, r'L: expected a 2x2 matrix .* got shape \(3, 3\)'),
    ([1.0, 2.0, 3.0], ShapeError, r'L: expected a 2x2 matrix'),
    (np.ones((1, 4)), ShapeError, r'got shape \(1, 4\)'),
    ([[1.0, 0.0], [0.0, math.nan]], NotFiniteError, r'L: expected finite values.*nan'),
    ([[1.0, math.inf], [0.0, 1.0]], NotFiniteError, r'L: expected finite values.*inf'),
])
def test_malformed_gain_is_rejected(L: object, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        NonlinearDisturbanceObserver(slave_arm(), L)


def test_batch_of_gains_names_the_bad_member() -> None:
    batch = np.stack((PAPER_L, np.diag([1.0, -1.0])))
    with pytest.raises(NotHurwitzError, match=r'batch member 1: '):
        NonlinearDisturbanceObserver(slave_arm(), batch)


# -- the continuous observer --------------------------------------------------------------
TAU = Sinusoid([-10.0, -50.0], [15.0, 10.0], [1.3, 0.7], [0.0, 0.5])  # open-loop torque


@pytest.mark.parametrize('variant', ['paper', 'friction_gravity_r'])
def test_continuous_estimation_error_obeys_eq_16(variant: str) -> None:
    # Plant (7) and observer (15) integrated together; e_d = d - d̂ must follow the
    # independent linear ODE ė_d = -L e_d + ḋ (16) for any r(q), f and g.
    if variant == 'paper':
        model, obs = slave_arm(), NonlinearDisturbanceObserver(slave_arm(), PAPER_L)
    else:
        model = general_arm()
        obs = NonlinearDisturbanceObserver(model, PAPER_L, r=r_free, r_jacobian=r_free_jacobian)
    d = PaperDisturbance()
    T = 5.0
    q0, qd0 = np.array([0.3, 1.2]), np.array([0.5, -0.4])
    delta0 = np.array([3.0, -4.0])  # an arbitrary start: e_d(0) ≠ 0

    def plant_and_observer(t: float, x: np.ndarray) -> np.ndarray:
        q, qd, delta = x[:2], x[2:4], x[4:]
        tau = TAU.value(t)
        return np.concatenate((qd, model.forward_dynamics(q, qd, tau + d.value(t)),
                               obs.rhs(delta, q, qd, tau)))

    ts = np.linspace(0.0, T, 501)
    sol = solve_ivp(plant_and_observer, (0.0, T), np.concatenate((q0, qd0, delta0)),
                    method='DOP853', t_eval=ts, rtol=1e-11, atol=1e-11)
    assert sol.success
    q, qd, delta = sol.y[:2].T, sol.y[2:4].T, sol.y[4:].T
    e_d = np.array([d.value(t) for t in ts]) - obs.estimate(delta, q, qd)

    ed0 = d.value(0.0) - obs.estimate(delta0, q0, qd0)
    ref = solve_ivp(lambda t, z: -PAPER_L @ z + d.derivative(t), (0.0, T), ed0,
                    method='DOP853', t_eval=ts, rtol=1e-12, atol=1e-12).y.T
    # d̂ = δ + p with |p| = |L M q̇| up to ~1e3: the solver's 1e-11 relative error on δ and p
    # gives ~1e-8 absolute on their sum; e_d itself is O(10-100) N m.
    assert_allclose(e_d, ref, rtol=0, atol=1e-6)
    assert np.abs(ref).max() > 10.0  # the comparison is not between two zeros


# -- the discrete observer ----------------------------------------------------------------
@pytest.mark.parametrize('h', [1e-3, 0.1, 1.0])
def test_discretize_is_the_exact_zero_order_hold(h: float) -> None:
    Phi, Gamma = discretize(PAPER_L, h)
    assert_allclose(Phi, expm(-PAPER_L * h), rtol=1e-12, atol=1e-14)
    quad, _ = quad_vec(lambda s: expm(-PAPER_L * s), 0.0, h, epsabs=1e-15, epsrel=1e-11,
                       norm='max')
    assert_allclose(Gamma, quad, rtol=1e-10, atol=1e-14)
    # L is invertible here, so Γ = L⁻¹ (I - Φ) as well.
    assert_allclose(Gamma, np.linalg.solve(PAPER_L, np.eye(2) - Phi), rtol=1e-9, atol=1e-14)


def sampled_motion(T: float, h_fine: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """Plant under a constant τ and d(t) (47), with the continuous observer alongside:
    ``t, q, qd, d̂_continuous`` every ``h_fine``."""
    model = slave_arm()
    obs = NonlinearDisturbanceObserver(model, PAPER_L)
    d = PaperDisturbance()
    tau = TAU_CONST

    def f(t: float, x: np.ndarray) -> np.ndarray:
        q, qd, delta = x[:2], x[2:4], x[4:]
        return np.concatenate((qd, model.forward_dynamics(q, qd, tau + d.value(t)),
                               obs.rhs(delta, q, qd, tau)))

    q0, qd0 = Q0, np.array([0.4, -0.3])
    ts = np.arange(0.0, T + h_fine / 2, h_fine)
    sol = solve_ivp(f, (0.0, T), np.concatenate((q0, qd0, -obs.p(q0, qd0))),
                    method='DOP853', t_eval=ts, rtol=1e-12, atol=1e-12)
    q, qd, delta = sol.y[:2].T, sol.y[2:4].T, sol.y[4:].T
    return ts, q, qd, obs.estimate(delta, q, qd)


TAU_CONST = np.array([-10.0, -50.0])  # held for the whole run, so every h sees one plant


def test_discrete_update_converges_to_continuous_observer_at_second_order() -> None:
    T, h_fine = 2.0, 2.5e-3
    ts, q, qd, d_hat_ref = sampled_motion(T, h_fine)
    errors = []
    for stride in (4, 2, 1):  # h = 10, 5, 2.5 ms
        obs = NonlinearDisturbanceObserver(slave_arm(), PAPER_L)
        est = [obs.reset(q[0], qd[0])]
        for k in range(stride, len(ts), stride):
            est.append(obs.update(q[k], qd[k], TAU_CONST, stride * h_fine))
        # Compared on the common (coarsest) grid.
        diff = np.array(est)[:: 4 // stride] - d_hat_ref[::4]
        errors.append(float(np.abs(diff).max()))
    assert errors[-1] > 1e-7  # far above the reference's ~1e-9
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # The linear part is exact and the trapezoidal input second order: 2² = 4 per halving.
    assert all(3.5 <= r <= 4.5 for r in ratios), (errors, ratios)


def run_discrete(obs: NonlinearDisturbanceObserver, ts: np.ndarray, q: np.ndarray,
                 qd: np.ndarray, start: int, stop: int) -> list[np.ndarray]:
    h = float(ts[1] - ts[0])
    return [obs.update(q[k], qd[k], TAU_CONST, h) for k in range(start, stop)]


def test_set_gain_keeps_the_estimate_continuous() -> None:
    ts, q, qd, _ = sampled_motion(1.0, 1e-3)
    obs = NonlinearDisturbanceObserver(slave_arm(), PAPER_L)
    obs.reset(q[0], qd[0])
    d_hat = run_discrete(obs, ts, q, qd, 1, 500)[-1]
    L2 = np.array([[20.0, 0.0], [5.0, 30.0]])
    p_old = obs.p(q[499], qd[499])
    obs.set_gain(L2, q[499], qd[499])
    assert_allclose(obs.L, L2)
    # p = L M q̇ changes by ~1e2 with L; δ is re-based so d̂ does not move (to round-off of
    # δ + p at |p| ~ 1e2).
    assert np.abs(obs.p(q[499], qd[499]) - p_old).max() > 1.0
    assert_allclose(obs.estimate(obs.delta, q[499], qd[499]), d_hat, rtol=0, atol=1e-10)
    # From there on it is the observer with gain L2 started at d̂.
    fresh = NonlinearDisturbanceObserver(slave_arm(), L2)
    fresh.reset(q[499], qd[499], d_hat)
    assert_allclose(run_discrete(obs, ts, q, qd, 500, 600),
                    run_discrete(fresh, ts, q, qd, 500, 600), rtol=0, atol=1e-9)


def test_set_gain_with_a_bad_gain_keeps_the_old_one() -> None:
    ts, q, qd, _ = sampled_motion(0.1, 1e-3)
    obs = NonlinearDisturbanceObserver(slave_arm(), PAPER_L)
    obs.reset(q[0], qd[0])
    run_discrete(obs, ts, q, qd, 1, 50)
    delta = obs.delta.copy()
    with pytest.raises(NotHurwitzError, match='eigenvalues'):
        obs.set_gain(-np.eye(2), q[49], qd[49])
    assert_allclose(obs.L, PAPER_L, rtol=0, atol=0)
    assert_allclose(obs.delta, delta, rtol=0, atol=0)


def test_batch_of_gains_equals_observers_run_one_by_one() -> None:
    ts, q, qd, _ = sampled_motion(0.2, 1e-3)
    gains = np.stack((PAPER_L, np.array([[20.0, 0.0], [5.0, 30.0]]), 2.0 * PAPER_L))
    batch = NonlinearDisturbanceObserver(slave_arm(), gains)
    singles = [NonlinearDisturbanceObserver(slave_arm(), Li) for Li in gains]
    # Each member sees the same motion, shifted by a member-specific offset of q.
    offsets = np.array([[0.0, 0.0], [0.1, -0.2], [-0.3, 0.05]])
    batch.reset(q[0] + offsets, qd[0])
    for s, off in zip(singles, offsets):
        s.reset(q[0] + off, qd[0])
    for k in range(1, len(ts)):
        got = batch.update(q[k] + offsets, np.broadcast_to(qd[k], (3, 2)), TAU_CONST, 1e-3)
        want = [s.update(q[k] + off, qd[k], TAU_CONST, 1e-3) for s, off in zip(singles, offsets)]
        # The same arithmetic per member, up to the order of float operations.
        assert_allclose(got, np.array(want), rtol=1e-12, atol=1e-9)


def test_reset_restarts_at_the_given_estimate() -> None:
    obs = NonlinearDisturbanceObserver(slave_arm(), PAPER_L)
    assert not obs.initialized
    with pytest.raises(CoreError, match='before reset'):
        obs.update(Q0, np.zeros(2), np.zeros(2), 1e-3)
    q, qd = np.array([0.3, 1.1]), np.array([1.5, -2.0])  # p = L M q̇ is far from 0 here
    assert_allclose(obs.reset(q, qd), [0.0, 0.0], atol=0)
    assert_allclose(obs.estimate(obs.delta, q, qd), [0.0, 0.0], atol=1e-12)
    d_hat = np.array([12.0, -34.0])
    assert_allclose(obs.reset(q, qd, d_hat), d_hat, atol=0)
    assert obs.initialized
    assert_allclose(obs.estimate(obs.delta, q, qd), d_hat, rtol=0, atol=1e-12)
    # At rest with τ = 0 and no disturbance the plant stays put and the true d is 0; one
    # update moves the estimate from d_hat toward 0 along e^{-L h}: d̂₁ = Φ d_hat.
    obs.reset(Q0, np.zeros(2), d_hat)
    Phi, _ = discretize(PAPER_L, 1e-3)
    assert_allclose(obs.update(Q0, np.zeros(2), np.zeros(2), 1e-3), Phi @ d_hat,
                    rtol=1e-12, atol=1e-12)
