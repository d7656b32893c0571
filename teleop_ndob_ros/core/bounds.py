"""Input-to-state-stability bounds of the paper, eqs. (19) and (25)-(36), for given gains.

* (19): ``lim |e_d| ≤ c sup|ḋ|`` with ``c = ∫₀^∞ ‖e^{-L t}‖ dt`` (spectral norm).
* (25): ``P = Pᵀ > 0`` and ``ε > 0`` with ``AᵀP + PA < -εP``. We take
  ``(A + ε/2 I)ᵀ P + P (A + ε/2 I) = -I``, which gives ``AᵀP + PA = -εP - I < -εP``, and
  choose ``ε ∈ (0, 2σ)`` (σ = the stability margin of A) to make (36) tightest.
* (28): ``ρ = sqrt(λ2 α / ((1-β) ε λ1 - λ2/α))``; minimised by ``α = 2λ2 / ((1-β) ε λ1)``,
  which gives ``ρ = 2 λ2 / ((1-β) ε λ1)``, smallest as ``β → 0⁺`` (β only sets the decay
  rate of the transient (33), not the ultimate bound). We use ``β = 1e-9``.
* (34), (36): ``lim |e| ≤ γ(c/μ sup|ḋ|)``, ``γ(r) = sqrt(λ2/λ1) ρ r``, where
  ``μ = min_q λ_min(M(q))`` so that ``‖M⁻¹‖ ≤ 1/μ`` (Assumption 1 needs this form: a lower
  bound on ``‖M‖`` alone does not bound ``‖M⁻¹‖``).

Both bounds are on Euclidean norms of the error vectors.

scipy's modules are imported in the functions that use them: importing them costs about 1 s
(``scipy.integrate`` alone about 0.5 s), and every node process imports the core.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .ndob import validate_observer_gain
from .ttc import error_system_matrix, validate_tracking_gains
from .validation import FloatArray

BETA = 1e-9


def _expm_neg_grid(L: FloatArray, t: FloatArray) -> FloatArray:
    """``e^{-L t}`` for every ``t``: ``(T, n, n)``. Through the eigendecomposition when L is
    well diagonalisable (fast, vectorised), else one ``expm`` per sample."""
    lam, V = np.linalg.eig(L)
    if np.linalg.cond(V) < 1e8:
        Vinv = np.linalg.inv(V)
        E = np.exp(-lam[None, :] * t[:, None])  # (T, n)
        return np.asarray(((V[None, :, :] * E[:, None, :]) @ Vinv).real)  # V diag(E) V⁻¹
    from scipy.linalg import expm

    return np.stack([expm(-L * ti) for ti in t])


def observer_c(L: object, *, points: int = 100001) -> float:
    """``c = ∫₀^∞ ‖e^{-L t}‖₂ dt`` of (19).

    ``‖e^{-Lt}‖ ≤ K e^{-σt}`` with σ the smallest real part of L's eigenvalues, so the
    integral is truncated at ``40/σ`` (the tail is below ``1e-17 K``) and evaluated with
    Simpson's rule on ``points`` samples of the spectral norm (a batched SVD).
    """
    Lm = np.asarray(L, dtype=float)
    Lm = validate_observer_gain(Lm, math.isqrt(Lm.size))
    sigma = float(np.min(np.linalg.eigvals(Lm).real))
    t = np.linspace(0.0, 40.0 / sigma, points)
    norms = spectral_norms(_expm_neg_grid(Lm, t))
    from scipy.integrate import simpson

    return float(simpson(norms, x=t))


def spectral_norms(M: FloatArray) -> FloatArray:
    """``‖M_t‖₂`` (the largest singular value) of each matrix of ``M`` ``(T, n, n)``: ``(T,)``.

    For n = 2 in closed form (several times faster than the batched SVD, which stays for
    n > 2), a sum of two non-negative terms, so without cancellation:
    ``σ₁ = hypot(a + d, c - b) / 2 + hypot(a - d, c + b) / 2`` for ``M = [[a, b], [c, d]]``.
    """
    if M.shape[1:] != (2, 2):
        return np.asarray(np.linalg.svd(M, compute_uv=False)[:, 0])
    a, b, c, d = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
    return np.asarray(0.5 * (np.hypot(a + d, c - b) + np.hypot(a - d, c + b)))


def lyapunov_p(A: FloatArray, eps: float) -> FloatArray:
    """``P`` solving ``(A + ε/2 I)ᵀ P + P (A + ε/2 I) = -I``: a certificate of (25)."""
    As = A + 0.5 * eps * np.eye(A.shape[0])
    from scipy.linalg import solve_continuous_lyapunov

    P = solve_continuous_lyapunov(As.T, -np.eye(A.shape[0]))
    return 0.5 * (P + P.T)


def _gain_for(A: FloatArray, eps: float, beta: float) -> tuple[float, FloatArray, float, float]:
    P = lyapunov_p(A, eps)
    lam = np.linalg.eigvalsh(P)
    lam1, lam2 = float(lam[0]), float(lam[-1])
    rho = 2.0 * lam2 / ((1.0 - beta) * eps * lam1)
    return math.sqrt(lam2 / lam1) * rho, P, lam1, lam2


@dataclass(frozen=True)
class IssBounds:
    """The bounds and every intermediate quantity, for a report or a JSON dump."""

    c: float
    sup_d_dot: float
    estimation_bound: float
    eps: float
    P: list[list[float]]
    lambda1: float
    lambda2: float
    mu: float
    alpha: float
    beta: float
    rho: float
    gamma_gain: float
    tracking_bound_rad: float

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def iss_bounds(L: object, p1: object, p2: object, *, mu: float, sup_d_dot: float) -> IssBounds:
    """Compute (19) and (36) for the gains in use.

    :param L: NDOB gain ``(n, n)``.
    :param p1, p2: TTC gains ``(n, n)``.
    :param mu: ``min_q λ_min(M(q))`` of the slave, kg m².
    :param sup_d_dot: ``sup_t |ḋ(t)|``, N m/s (may be ``inf``).
    """
    Lm = np.asarray(L, dtype=float)
    n = math.isqrt(Lm.size)
    Lm = validate_observer_gain(Lm, n)
    P1, P2 = validate_tracking_gains(p1, p2, n)
    c = observer_c(Lm)
    A = error_system_matrix(P1, P2)
    margin = float(-np.max(np.linalg.eigvals(A).real))
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(lambda e: _gain_for(A, e, BETA)[0],
                          bounds=(1e-6 * 2 * margin, (1 - 1e-6) * 2 * margin),
                          method='bounded', options={'xatol': 1e-10 * margin})
    eps = float(res.x)
    gamma_gain, P, lam1, lam2 = _gain_for(A, eps, BETA)
    alpha = 2.0 * lam2 / ((1.0 - BETA) * eps * lam1)
    rho = 2.0 * lam2 / ((1.0 - BETA) * eps * lam1)
    est = c * sup_d_dot
    return IssBounds(c=c, sup_d_dot=sup_d_dot, estimation_bound=est, eps=eps,
                     P=P.tolist(), lambda1=lam1, lambda2=lam2, mu=mu, alpha=alpha, beta=BETA,
                     rho=rho, gamma_gain=gamma_gain, tracking_bound_rad=gamma_gain * est / mu)
