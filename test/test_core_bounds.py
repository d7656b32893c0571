"""The ISS bounds (19) and (25)-(36): their ingredients against independent computations,
the error dynamics (21)-(22) they rest on, and a run of the paper scenario inside them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _core_helpers import (
    PAPER_DURATION_S,
    PAPER_L,
    PAPER_P1,
    PAPER_P2,
    T_FROM_S,
    loop_run,
    paper_setup,
    slave_arm,
)
from numpy.testing import assert_allclose
from scipy.optimize import minimize_scalar

from teleop_ndob_ros.core import (
    NotHurwitzError,
    PaperDisturbance,
    Sinusoid,
    Step,
    error_metrics,
    error_system_matrix,
    iss_bounds,
    observer_c,
    simulate_continuous,
    sup_norm,
    validate_tracking_gains,
)
from teleop_ndob_ros.core.bounds import BETA, lyapunov_p

# Unequal gains, so that the corrected A = [[0, I], [-p2, -p1]] differs from the printed
# [[0, I], [-p1, -p2]]; A's eigenvalues are -2, -6, -1.61, -12.39.
P1_UNEQUAL = np.diag([8.0, 14.0])
P2_UNEQUAL = np.array([[12.0, 3.0], [0.0, 20.0]])


# -- the paper run inside its bounds ------------------------------------------------------
def test_paper_run_stays_inside_the_iss_bounds() -> None:
    slave = slave_arm()
    d = PaperDisturbance()
    b = iss_bounds(PAPER_L, PAPER_P1, PAPER_P2, mu=slave.min_inertia_eigenvalue(),
                   sup_d_dot=sup_norm(d, 0.0, PAPER_DURATION_S))
    res = loop_run('observer')
    m = error_metrics(res.t, res.q_m, res.q, res.d, res.d_hat, t_from_s=T_FROM_S)
    assert m['samples'] == round((PAPER_DURATION_S - T_FROM_S) * 1000) + 1
    assert m['estimation_norm_max'] <= b.estimation_bound  # (19)
    assert m['tracking_norm_max_rad'] <= b.tracking_bound_rad  # (36)


def test_sup_norm_of_the_paper_disturbance_derivative() -> None:
    # ḋ = [2 cos(0.1 t), 40 cos(2 t)]: both cosines are 1 at t = 0, so sup |ḋ| = √(4 + 1600).
    assert sup_norm(PaperDisturbance(), 0.0, 60.0) == pytest.approx(math.sqrt(1604.0),
                                                                     rel=1e-12)
    # sup |d| over [0, 60]: 10 + 20 sin(0.1 t) peaks at t = 5π s, 50 + 20 sin(2 t) at
    # t = π/4 + kπ, and near t = 15.7 both are close to their peaks: |d| < √(30² + 70²).
    assert sup_norm(PaperDisturbance(), 0.0, 60.0, derivative=False) <= math.hypot(30, 70)
    assert math.isinf(sup_norm(Step([0.0], [1.0], 1.0), 0.0, 2.0))
    assert sup_norm(Step([0.0], [1.0], 1.0, rise_time_s=0.5), 0.0, 2.0) == pytest.approx(2.0)


@pytest.mark.parametrize('profile', [
    PaperDisturbance(),
    Sinusoid([1.0, 0.0, 2.0], [3.0, 0.0, 0.5], [0.7, 1.0, 9.0], [0.1, 0.0, -1.0]),
    Sinusoid(np.zeros((2, 3)), np.ones((2, 3)), [[1.0, 2.0, 3.0], [0.5, 0.25, 4.0]],
             np.zeros((2, 3))),
], ids=['paper', 'sinusoid', 'sinusoid-batch'])
def test_sup_norm_all_samples_at_once_equals_the_sample_loop(profile: object) -> None:
    # derivative_many (every sample in one array) against derivative at each sample.
    loop = max(float(np.linalg.norm(profile.derivative(float(t))))  # type: ignore[attr-defined]
               for t in np.arange(0.0, 20.0 + 5e-4, 1e-3))
    assert sup_norm(profile, 0.0, 20.0) == pytest.approx(loop, rel=1e-12)  # type: ignore[arg-type]


# -- (19) -----------------------------------------------------------------------------------
def norm_integral_trapezoid(L: np.ndarray, t_end: float, samples: int) -> float:
    """``∫₀^t_end ‖e^{-L t}‖₂ dt`` by the trapezoid rule, e^{-L t} from the eigenvectors."""
    lam, V = np.linalg.eig(-L)
    Vinv = np.linalg.inv(V)
    t = np.linspace(0.0, t_end, samples)
    E = np.einsum('ij,tj,jk->tik', V, np.exp(lam[None, :] * t[:, None]), Vinv).real
    return float(np.trapezoid(np.linalg.norm(E, ord=2, axis=(1, 2)), t))


@pytest.fixture(scope='module')
def paper_c() -> float:
    """``observer_c`` of the paper's L, computed once: it takes ~1 s."""
    return observer_c(PAPER_L)


def test_observer_c_equals_an_independent_quadrature(paper_c: float) -> None:
    # ‖e^{-L t}‖ ≤ K e^{-5 t}: the tail past 10 s is below e^{-50}. The trapezoid error on
    # 200 001 points is ~h² T max|f''| / 12 ~ 1e-10 x 25.
    c = paper_c
    assert c == pytest.approx(norm_integral_trapezoid(PAPER_L, 10.0, 200_001), rel=1e-7)
    assert c > 1.0 / 5.0  # ‖e^{-Lt}‖ ≥ e^{-5t} (spectral radius), so c ≥ 1/5; L is not normal


@pytest.mark.parametrize(('L', 'expected'), [
    (np.diag([3.0, 7.0]), 1.0 / 3.0),  # ‖e^{-Lt}‖ = e^{-3 t}
    (np.array([[2.0, 5.0], [-5.0, 2.0]]), 1.0 / 2.0),  # e^{-2t} times a rotation
])
def test_observer_c_for_normal_gains_is_one_over_the_decay_rate(L: np.ndarray,
                                                                 expected: float) -> None:
    assert observer_c(L) == pytest.approx(expected, rel=1e-9)


# -- (22), (25) -----------------------------------------------------------------------------
def test_error_system_matrix_is_the_corrected_eq_22() -> None:
    A = error_system_matrix(P1_UNEQUAL, P2_UNEQUAL)
    Z, eye = np.zeros((2, 2)), np.eye(2)
    assert_allclose(A, np.block([[Z, eye], [-P2_UNEQUAL, -P1_UNEQUAL]]), rtol=0, atol=0)
    # Only for p1 = p2 is it the printed [[0, I], [-p1, -p2]].
    assert np.abs(A - np.block([[Z, eye], [-P1_UNEQUAL, -P2_UNEQUAL]])).max() > 1.0
    # e = [1, 0, 0, 0]ᵀ: ë = -p2 e for a position error alone, as (21) says.
    x = np.array([0.3, -0.2, 0.0, 0.0])
    assert_allclose((A @ x)[2:], -P2_UNEQUAL @ x[:2])


def test_unstable_tracking_gains_are_rejected() -> None:
    with pytest.raises(NotHurwitzError, match='eigenvalues are'):
        validate_tracking_gains(-np.eye(2), np.eye(2), 2)
    with pytest.raises(NotHurwitzError, match=r'eq\. 22'):
        validate_tracking_gains(np.eye(2), -np.eye(2), 2)


@pytest.mark.parametrize('gains', ['paper', 'unequal'])
def test_lyapunov_p_certifies_eq_25(gains: str) -> None:
    p1, p2 = (PAPER_P1, PAPER_P2) if gains == 'paper' else (P1_UNEQUAL, P2_UNEQUAL)
    A = error_system_matrix(p1, p2)
    margin = -np.linalg.eigvals(A).real.max()
    for eps in (0.1 * margin, margin, 1.9 * margin):
        P = lyapunov_p(A, eps)
        assert_allclose(P, P.T, rtol=0, atol=0)
        assert np.linalg.eigvalsh(P).min() > 0.0
        Q = A.T @ P + P @ A + eps * P
        assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).max() < 0.0  # (25): AᵀP + PA < -εP
        # The construction makes it exactly -I (to the conditioning of the Lyapunov solve).
        assert_allclose(Q, -np.eye(4), rtol=0, atol=1e-8 * np.abs(P).max())


def test_iss_bounds_are_consistent_with_their_ingredients(paper_c: float) -> None:
    slave = slave_arm()
    mu = slave.min_inertia_eigenvalue()
    sup = sup_norm(PaperDisturbance(), 0.0, 60.0)
    b = iss_bounds(PAPER_L, P1_UNEQUAL, P2_UNEQUAL, mu=mu, sup_d_dot=sup)
    A = error_system_matrix(P1_UNEQUAL, P2_UNEQUAL)
    margin = -np.linalg.eigvals(A).real.max()
    assert 0.0 < b.eps < 2.0 * margin
    P = lyapunov_p(A, b.eps)
    assert_allclose(b.P, P, rtol=1e-9, atol=1e-12)
    lam = np.linalg.eigvalsh(P)
    assert b.lambda1 == pytest.approx(lam[0], rel=1e-12)
    assert b.lambda2 == pytest.approx(lam[-1], rel=1e-12)
    assert b.c == pytest.approx(paper_c, rel=1e-12)
    assert b.estimation_bound == pytest.approx(b.c * sup, rel=1e-12)  # (19)

    # (28): ρ(α) = sqrt(λ2 α / ((1-β) ε λ1 - λ2/α)), minimised over admissible α > 0,
    # independently of the closed form the module uses.
    k = (1.0 - BETA) * b.eps * b.lambda1

    def rho(alpha: float) -> float:
        den = k - b.lambda2 / alpha
        return math.sqrt(b.lambda2 * alpha / den) if den > 0 else math.inf

    a_min = b.lambda2 / k
    best = minimize_scalar(rho, bounds=(a_min * (1 + 1e-9), 100 * a_min), method='bounded',
                           options={'xatol': 1e-12 * a_min})
    assert b.rho == pytest.approx(best.fun, rel=1e-6)
    assert b.alpha == pytest.approx(best.x, rel=1e-3)  # a flat minimum: x is less sharp
    # (34), (36): γ(r) = sqrt(λ2/λ1) ρ r at r = c sup|ḋ| / μ.
    assert b.gamma_gain == pytest.approx(math.sqrt(b.lambda2 / b.lambda1) * b.rho, rel=1e-12)
    assert b.tracking_bound_rad == pytest.approx(b.gamma_gain * b.c * sup / mu, rel=1e-12)
    # ε was chosen to make (36) tightest: nearby ε give a larger γ.
    for factor in (0.9, 1.1):
        P_other = lyapunov_p(A, factor * b.eps)
        l_other = np.linalg.eigvalsh(P_other)
        rho_other = 2 * l_other[-1] / ((1 - BETA) * factor * b.eps * l_other[0])
        assert math.sqrt(l_other[-1] / l_other[0]) * rho_other >= b.gamma_gain


# -- (21) along a run -----------------------------------------------------------------------
def test_tracking_error_obeys_eq_21_along_a_continuous_run() -> None:
    # With (20) in (7): ë + p1 ė + p2 e = M⁻¹(q) e_d (21). Checked with p1 ≠ p2, where the
    # paper's printed A (22) would give ë + p2 ė + p1 e instead.
    slave = slave_arm()
    res = simulate_continuous(paper_setup(p1=P1_UNEQUAL, p2=P2_UNEQUAL, duration_s=5.0))
    h = 1e-3
    e, ed = res.q - res.q_m, res.qd - res.qd_m
    edd = (ed[:-4] - 8 * ed[1:-3] + 8 * ed[3:-1] - ed[4:]) / (12 * h)  # error h⁴|e⁽⁵⁾|/30
    k = slice(2, -2)
    v = np.linalg.solve(slave.mass_matrix(res.q[k]), (res.d - res.d_hat)[k][..., None])[..., 0]
    residual = edd + ed[k] @ P1_UNEQUAL.T + e[k] @ P2_UNEQUAL.T - v
    printed = edd + ed[k] @ P2_UNEQUAL.T + e[k] @ P1_UNEQUAL.T - v
    scale = np.abs(v).max()
    assert scale > 1.0  # e_d is not small in the first seconds
    # FD truncation and the reference's 1e-10 tolerance: ~1e-7 of |M⁻¹ e_d|; 1e-4 is the
    # tolerance, while the printed form misses by O(10 %).
    assert np.abs(residual).max() <= 1e-4 * scale
    assert np.abs(printed).max() >= 1e-2 * scale


def test_spectral_norms_of_2x2_in_closed_form_equal_the_svd() -> None:
    from teleop_ndob_ros.core.bounds import spectral_norms

    rng = np.random.default_rng(7)
    M = rng.normal(size=(500, 2, 2)) * rng.uniform(1e-6, 1e3, size=(500, 1, 1))
    M[0] = [[1.0, 2.0], [2.0, 4.0]]  # singular: det = 0
    M[1] = np.eye(2) * 3.0  # two equal singular values: discriminant 0
    assert_allclose(spectral_norms(M), np.linalg.svd(M, compute_uv=False)[:, 0], rtol=1e-12)
    M3 = rng.normal(size=(20, 3, 3))  # n > 2: the batched SVD
    assert_allclose(spectral_norms(M3), np.linalg.svd(M3, compute_uv=False)[:, 0])
