"""The nonlinear disturbance observer (NDOB), paper Section IV, eqs. (9)-(16).

The observer estimates ``d`` in ``M(q) q̈ + C + f + g = τ + d`` (7) from positions and
velocities only. With the auxiliary state ``δ = d̂ - p(q, q̇)`` (10) and
``p(q, q̇) = L M(q) q̇ + r(q)`` (13), eq. (15) as corrected in docs/equations.md reads::

    δ̇ = -L δ - (L Ṁ(q, q̇) q̇ + (∂r/∂q) q̇) + L (C + f + g - τ - p)        (15)
    d̂ = δ + p                                                              (10)

so the estimation error ``e_d = d - d̂`` obeys ``ė_d = -L e_d + ḋ`` (16): it converges for a
constant ``d`` (Remark 2) whenever ``-L`` is Hurwitz, for any ``L``, not only symmetric ones.

Discrete update (what the ``ndob`` node and the offline simulator run): (15) is linear in δ
with the input ``u(t) = u₀(q, q̇) - L τ``. Over one sample period ``h`` the torque is held
(sample-and-hold), so the update is the exponential integrator with a trapezoidal input::

    δ_{k+1} = Φ δ_k + Γ ((u₀(q_k, q̇_k) + u₀(q_{k+1}, q̇_{k+1})) / 2 - L τ_k)
    Φ = e^{-L h},  Γ = ∫₀^h e^{-L s} ds

The linear part is exact (stable for every Hurwitz ``-L`` and every ``h``); the input term is
second-order accurate. ``h`` is the true stamp difference of the two samples: a fixed period
in lockstep and offline (one cached ``expm``), any value for a real driver's jittery stream
(``variable_h``: the same ``(Φ, Γ)`` from the eigen-decomposition of L, see
:func:`discretize_spectral`). ``d̂_{k+1} = δ_{k+1} + p(q_{k+1}, q̇_{k+1})`` uses the newest sample,
so the estimate adds no delay.

Longer than 400 lines because the observer's one-arm kernels (the same update on arrays,
compiled by core/jit.py) sit beside the component form they are checked against, on the
buffer the observer class owns.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .errors import CoreError
from .jit import Kernels
from .linalg import Mat, Vec, add_c, array_form, join, matvec_c, split, split_mat, sub_c
from .robot import RobotModel, component_form
from .validation import FloatArray, as_square, hurwitz_members, require_hurwitz, require_sampled


def validate_observer_gain(L: object, n: int, h_s: float | None = None) -> FloatArray:
    """Return ``L`` as an ``(n, n)`` array after checking it is finite, ``-L`` is Hurwitz
    (16) and, with the sample period ``h_s``, that the observer's poles are slow enough for
    it (:func:`~.validation.require_sampled`: the discrete pole ``e^{-λh}`` of the update
    must not be too close to 0).

    :raises ShapeError, NotFiniteError, NotHurwitzError, SamplingError: with the value named.
    """
    Lm = as_square(L, n, 'L')
    require_hurwitz(-Lm, '-L (NDOB gain, eq. 16)')
    if h_s is not None:
        require_sampled(-Lm, h_s, '-L (NDOB gain, eq. 16)')
    return Lm


_DISC_CACHE_SIZE = 32


def discretize(L: FloatArray, h_s: float) -> tuple[FloatArray, FloatArray]:
    """``(Φ, Γ) = (e^{-L h}, ∫₀^h e^{-L s} ds)``, from one matrix exponential.

    ``expm([[-L, I], [0, 0]] h) = [[Φ, Γ], [0, I]]``; no inverse of L is needed.
    Batched gains ``(..., n, n)`` give batched results.
    """
    n = L.shape[-1]
    block = np.zeros(L.shape[:-2] + (2 * n, 2 * n))
    block[..., :n, :n] = -L * h_s
    block[..., :n, n:] = np.eye(n) * h_s
    from scipy.linalg import expm  # 0.5 s to import: only where L is discretised this way

    E = expm(block)
    return E[..., :n, :n], E[..., :n, n:]


def spectral_form(L: FloatArray) -> tuple[Any, Any, Any] | None:
    """``(λ, V, V⁻¹)`` with ``L = V diag(λ) V⁻¹``, or None when L is batched or not safely
    diagonalisable (``cond(V) > 1e8``): :func:`discretize` is then the way."""
    if L.ndim != 2:
        return None
    lam, V = np.linalg.eig(L)
    if not np.isfinite(lam).all() or np.linalg.cond(V) > 1e8:
        return None
    return lam, V, np.linalg.inv(V)


def discretize_spectral(spectral: tuple[Any, Any, Any], h_s: float
                        ) -> tuple[FloatArray, FloatArray]:
    """:func:`discretize` for a diagonalisable L from its :func:`spectral_form`, exactly
    (to rounding): ``Φ = V diag(e^{-λh}) V⁻¹``, ``Γ = V diag((1 - e^{-λh}) / λ) V⁻¹``
    (``λ ≠ 0``: ``-L`` is Hurwitz). n exponentials and two n x n products, no ``expm``;
    as arrays, from the one formula of :class:`_SpectralDisc`."""
    Phi, Gamma = _SpectralDisc(spectral)(h_s)
    return np.array(Phi, dtype=float), np.array(Gamma, dtype=float)


def _one_minus_exp_over(lam: complex, h_s: float) -> complex:
    # (1 - e^{-λh}) / λ without the cancellation of 1 - e^{-x} for small x:
    # e^{-a-ib} - 1 = expm1(-a) cos b - 2 sin²(b/2) - i e^{-a} sin b
    a, b = lam.real * h_s, lam.imag * h_s
    em1 = complex(math.expm1(-a) * math.cos(b) - 2.0 * math.sin(b / 2.0) ** 2,
                  -math.exp(-a) * math.sin(b))
    return -em1 / lam


class _SpectralDisc:
    """(Φ, Γ) in component form for any h from ``L = Σ_k λ_k W_k`` (``W_k = v_k w_kᵀ``, the
    eigenprojectors): plain Python complex arithmetic, about 2n³ multiply-adds."""

    def __init__(self, spectral: tuple[Any, Any, Any]) -> None:
        lam, V, Vinv = spectral
        self.n = n = len(lam)
        self.lam = [complex(x) for x in lam]
        # n > 2 (a URDF arm): numpy's products, ~10x faster than the 2n³ Python ones at n = 6
        self._lam_a = np.asarray(lam, dtype=complex)
        self._V = np.asarray(V, dtype=complex)
        self._Vinv = np.asarray(Vinv, dtype=complex)
        self.W = [[[complex(V[i, k] * Vinv[k, j]) for j in range(n)] for i in range(n)]
                  for k in range(n)]

    def __call__(self, h_s: float) -> tuple[Mat, Mat]:
        n, W = self.n, self.W
        e = [cmath.exp(-x * h_s) for x in self.lam]
        g = [_one_minus_exp_over(x, h_s) for x in self.lam]
        if n == 2:  # the rig's case, unrolled: about 3 us instead of 15
            (e0, e1), (g0, g1), (A, B) = e, g, W
            (a00, a01), (a10, a11) = A
            (b00, b01), (b10, b11) = B
            return (((a00 * e0 + b00 * e1).real, (a01 * e0 + b01 * e1).real),
                    ((a10 * e0 + b10 * e1).real, (a11 * e0 + b11 * e1).real)), \
                   (((a00 * g0 + b00 * g1).real, (a01 * g0 + b01 * g1).real),
                    ((a10 * g0 + b10 * g1).real, (a11 * g0 + b11 * g1).real))
        V, Vinv = self._V, self._Vinv
        ea, ga = np.array(e), np.array(g)
        Phi = tuple(map(tuple, ((V * ea) @ Vinv).real.tolist()))
        Gam = tuple(map(tuple, ((V * ga) @ Vinv).real.tolist()))
        return Phi, Gam


# -- the array path of one URDF arm (A = I, r = 0): (13), (15) and (10) as kernels ---------
# Rows of the observer's buffer: the state δ and u₀ of the last update, p and d̂ of the
# last sample, the torque held, scratch.
_DELTA, _U0, _P, _DHAT, _TAU, _W0, _W1, _W2 = range(8)


def _matvec(A: Any, x: Any, out: Any) -> None:
    # out = A x, each row summed left to right
    n = x.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s = s + A[i, j] * x[j]
        out[i] = s


def _p_and_drift(L: Any, M: Any, nle: Any, b: Any, C: Any, v: Any, S: Any,
                 row: int) -> None:
    # p = L M(q) q̇ (13) into S[_P], and (15)'s drift u₀ = L (C + f + g - p) - L Ṁ q̇ (the
    # terms without -Lδ and -Lτ) into S[row], as L ((C + f + g - p) - Ṁ q̇), from Pinocchio's
    # n = C q̇ + g, its Coriolis matrix C_θ (Ṁ = C_θ + C_θᵀ) and the friction f = b ⊙ q̇.
    n = v.shape[0]
    w = S[_W0]
    p = S[_P]
    _matvec(M, v, w)
    _matvec(L, w, p)
    for i in range(n):
        c = 0.0
        ct = 0.0
        for j in range(n):
            c = c + C[i, j] * v[j]
            ct = ct + C[j, i] * v[j]
        w[i] = ((nle[i] + b[i] * v[i]) - p[i]) - (c + ct)
    _matvec(L, w, S[row])


def _drift_kernel(L: Any, M: Any, nle: Any, b: Any, C: Any, v: Any, S: Any) -> None:
    # reset: p and u₀ of the first sample into S[_P] and S[_U0]
    _p_and_drift(L, M, nle, b, C, v, S, _U0)


def _update_kernel(L: Any, Phi: Any, Gamma: Any, M: Any, nle: Any, b: Any, C: Any, v: Any,
                   S: Any) -> None:
    # update_c's step: u₀ of the new sample, u = (u₀_k + u₀_{k+1}) / 2 - L τ_k, then
    # δ_{k+1} = Φ δ_k + Γ u and d̂_{k+1} = δ_{k+1} + p (10); τ_k in S[_TAU].
    n = v.shape[0]
    _p_and_drift(L, M, nle, b, C, v, S, _W1)
    u0p = S[_U0]
    u0 = S[_W1]
    u = S[_W2]
    d = S[_DELTA]
    w = S[_W0]
    _matvec(L, S[_TAU], u)
    for i in range(n):
        u[i] = 0.5 * (u0p[i] + u0[i]) - u[i]
    for i in range(n):
        x = 0.0
        y = 0.0
        for j in range(n):
            x = x + Phi[i, j] * d[j]
            y = y + Gamma[i, j] * u[j]
        w[i] = x + y
    for i in range(n):
        d[i] = w[i]
        u0p[i] = u0[i]
        S[_DHAT, i] = w[i] + S[_P, i]


#: The observer's kernels (core/jit.py): ``(_drift_kernel, _update_kernel)``.
KERNELS = Kernels((_drift_kernel, _update_kernel), helpers=(_matvec, _p_and_drift))


class NonlinearDisturbanceObserver:
    """NDOB (10)-(15) for any n-joint :class:`~teleop_ndob_ros.core.robot.RobotModel`.

    Continuous form: :meth:`rhs` and :meth:`estimate`. Discrete form, stateful:
    :meth:`reset` on the first sample, then :meth:`update` on each new sample.

    :param model: the *nominal* model of the slave.
    :param L: gain, ``(n, n)`` or ``(..., n, n)`` for a batch; ``-L`` must be Hurwitz.
    :param r: the free function ``r(q)`` of (13), ``(..., n) -> (..., n)``; default 0.
    :param r_jacobian: ``∂r/∂q``, ``(..., n) -> (..., n, n)``; required with ``r``.
    :param variable_h: the sample period varies (a realtime stream's true stamp
        differences): each new ``h`` is discretised by :func:`discretize_spectral` instead of
        an ``expm`` (falls back to ``expm`` for a defective L).
    """

    def __init__(self, model: RobotModel, L: object, *,
                 r: Callable[[FloatArray], FloatArray] | None = None,
                 r_jacobian: Callable[[FloatArray], FloatArray] | None = None,
                 variable_h: bool = False) -> None:
        if (r is None) != (r_jacobian is None):
            raise CoreError('r and r_jacobian go together: give both or neither')
        self.variable_h = variable_h
        self.model = model
        self.n = model.n
        self._r = r
        self._r_jacobian = r_jacobian
        self._mass_matrix_c = component_form(model, 'mass_matrix')
        self._bias_c = component_form(model, 'bias')
        self._mdot_qd_c = component_form(model, 'mdot_qd')
        # One URDF arm (A = I): M, n = C q̇ + g, Pinocchio's C_θ and the friction b as arrays
        # from one call per sample (UrdfArm.state_terms_c), the products in this module's
        # kernels; None: the component forms.
        self._terms_c = (getattr(model, 'state_terms_c', None)
                         if getattr(model, 'array_stage_ready', False) else None)
        self.L = self._check_gain(L)
        self._delta_c: Vec | None = None
        self._u0_prev: Vec | None = None
        # The array path keeps δ and u₀ in this buffer (rows _DELTA, _U0, ...); while
        # _in_buffer the tuples above are stale and _sync_c brings them up to date.
        self._S = np.zeros((8, self.n)) if self._terms_c is not None else None
        self._in_buffer = False
        self._estimate_a: tuple[Vec, FloatArray] | None = None  # (d̂ returned, as an array)

    # Gains and state live in component form (see :mod:`.linalg`); ``L`` and ``delta`` are
    # their array views.
    @property
    def L(self) -> FloatArray:
        """The gain ``(n, n)`` (or ``(..., n, n)``), 1/s."""
        return self._L

    @L.setter
    def L(self, value: FloatArray) -> None:
        self._L = np.asarray(value, dtype=float)
        self._Lc = split_mat(self._L)
        # (Φ, Γ) per period: a realtime graph that skips samples sees h = 1, 2, 3 … periods,
        # and one expm per update would cost more than the rest of the observer.
        self._disc: dict[float, tuple[Mat, Mat]] = {}
        self._disc_a: dict[float, tuple[FloatArray, FloatArray]] = {}
        spectral = spectral_form(self._L) if self.variable_h else None
        self._spectral = None if spectral is None else _SpectralDisc(spectral)

    @property
    def delta(self) -> FloatArray | None:
        """The auxiliary state ``δ`` of (10), N m; None before :meth:`reset`."""
        self._sync_c()
        return None if self._delta_c is None else join(self._delta_c)

    @delta.setter
    def delta(self, value: FloatArray | None) -> None:
        self._sync_c()
        self._delta_c = None if value is None else split(np.array(value, dtype=float))

    def _sync_c(self) -> None:
        # the component state from the array path's buffer, when that holds it
        if self._in_buffer:
            S = self._S
            assert S is not None
            self._delta_c = tuple(S[_DELTA].tolist())
            self._u0_prev = tuple(S[_U0].tolist())
            self._in_buffer = False

    def _check_gain(self, L: object) -> FloatArray:
        Lm = np.asarray(L, dtype=float)
        if Lm.ndim > 2:  # a batch of gains: check each
            flat = Lm.reshape(-1, self.n, self.n)
            if hurwitz_members(-flat).all():
                return Lm  # all valid: one batched eigvals instead of B calls
            for i, Li in enumerate(flat):
                try:
                    validate_observer_gain(Li, self.n)
                except CoreError as exc:
                    raise type(exc)(f'batch member {i}: {exc}') from None
            return Lm
        return validate_observer_gain(Lm, self.n)

    # -- the equations, each once in component form (see :mod:`.linalg`) -----------------
    def p_c(self, q: Vec, qd: Vec) -> Vec:
        """``p(q, q̇) = L M(q) q̇ + r(q)``, eq. (13), N m."""
        out = matvec_c(self._Lc, matvec_c(self._mass_matrix_c(q), qd))
        if self._r is not None:
            out = add_c(out, split(np.asarray(self._r(join(q)), dtype=float)))
        return out

    def _drift_and_p(self, q: Vec, qd: Vec) -> tuple[Vec, Vec]:
        # u₀ = -(L Ṁ q̇ + (∂r/∂q) q̇) + L (C + f + g - p): eq. (15) without -Lδ and -Lτ.
        p = self.p_c(q, qd)
        inner = sub_c(sub_c(self._bias_c(q, qd), p), self._mdot_qd_c(q, qd))
        u0 = matvec_c(self._Lc, inner)
        if self._r_jacobian is not None:
            u0 = sub_c(u0, matvec_c(split_mat(np.asarray(self._r_jacobian(join(q)),
                                                         dtype=float)), qd))
        return u0, p

    def _arrays(self, q: Vec) -> bool:
        # the array path: one arm (float components), one gain, r = 0
        return (self._terms_c is not None and type(q[0]) is float and self._L.ndim == 2
                and self._r is None)

    def _drift_and_p_a(self, q: Vec, qd: Vec) -> tuple[Vec, Vec]:
        # _drift_and_p on arrays (one URDF arm, r = 0): the same formula, in the kernel
        _, va, M, nle, C, b = self._terms_c(q, qd)  # type: ignore[misc]
        S = self._S
        KERNELS.get()[0](self._L, M, nle, b, C, va, S)
        return tuple(S[_U0].tolist()), tuple(S[_P].tolist())  # type: ignore[index]

    def rhs_c(self, delta: Vec, q: Vec, qd: Vec, tau: Vec) -> Vec:
        """``δ̇ = -L δ - (L Ṁ q̇ + (∂r/∂q) q̇) + L (C + f + g - τ - p)``, eq. (15), N m/s."""
        u0, _ = self._drift_and_p(q, qd)
        return sub_c(u0, matvec_c(self._Lc, add_c(delta, tau)))

    def estimate_c(self, delta: Vec, q: Vec, qd: Vec) -> Vec:
        """``d̂ = δ + p(q, q̇)``, eq. (10), N m."""
        return _estimate_10(delta, self.p_c(q, qd))

    # -- the discrete observer: (15) discretised (module docstring) -----------------------
    def reset_c(self, q: Vec, qd: Vec, d_hat: Vec | None = None) -> Vec:
        """Start (or restart after a gap) at sample ``(q, q̇)`` with estimate ``d_hat``.

        ``δ = d̂ - p(q, q̇)`` (10), so the estimate continues from ``d_hat`` without a jump
        (default 0). Returns the estimate, N m.
        """
        self._in_buffer = False
        if self._arrays(q):
            u0, p = self._drift_and_p_a(q, qd)
        else:
            u0, p = self._drift_and_p(q, qd)
        d0 = tuple([_zero_like(c) for c in p]) if d_hat is None else d_hat
        self._delta_c = sub_c(d0, p)
        self._u0_prev = u0
        return tuple([a + _zero_like(c) for a, c in zip(d0, p)])  # d0, broadcast like p

    @property
    def initialized(self) -> bool:
        """True once :meth:`reset` has seen a first sample."""
        return self._delta_c is not None

    def update_c(self, q: Vec, qd: Vec, tau_held: Vec, h_s: float) -> Vec:
        """Advance one sample period and return ``d̂`` at the new sample, N m:
        ``δ_{k+1} = Φ δ_k + Γ ((u₀(q_k, q̇_k) + u₀(q_{k+1}, q̇_{k+1})) / 2 - L τ_k)``, then
        ``d̂_{k+1} = δ_{k+1} + p(q_{k+1}, q̇_{k+1})`` (10).

        :param q: joint positions at the new sample, rad.
        :param qd: joint velocities at the new sample, rad/s.
        :param tau_held: torque applied over the period just ended, N m.
        :param h_s: the period, s.
        """
        if self._delta_c is None or self._u0_prev is None:
            raise CoreError('NDOB.update before reset: call reset() on the first sample')
        disc = self._disc.get(h_s)
        if disc is None:
            if len(self._disc) >= _DISC_CACHE_SIZE:
                self._disc.clear()
            if self._spectral is not None:
                disc = self._disc[h_s] = self._spectral(h_s)
            else:
                Phi, Gamma = discretize(self._L, h_s)
                disc = self._disc[h_s] = (split_mat(Phi), split_mat(Gamma))
        Phi_c, Gamma_c = disc
        if self._arrays(q):
            return self._update_a(q, qd, tau_held, h_s, disc)
        self._sync_c()
        u0, p = self._drift_and_p(q, qd)
        u = sub_c(tuple([0.5 * (a + b) for a, b in zip(self._u0_prev, u0)]),
                  matvec_c(self._Lc, tau_held))
        self._delta_c = add_c(matvec_c(Phi_c, self._delta_c), matvec_c(Gamma_c, u))
        self._u0_prev = u0
        return _estimate_10(self._delta_c, p)

    def _update_a(self, q: Vec, qd: Vec, tau_held: Vec, h_s: float,
                  disc: tuple[Mat, Mat]) -> Vec:
        # update_c on arrays (one URDF arm): the same formula, in the kernel, on the buffer
        # that holds δ and u₀ from one update to the next.
        disc_a = self._disc_a.get(h_s)
        if disc_a is None:
            if len(self._disc_a) >= _DISC_CACHE_SIZE:
                self._disc_a.clear()
            disc_a = self._disc_a[h_s] = (np.array(disc[0], dtype=float),
                                          np.array(disc[1], dtype=float))
        _, va, M, nle, C, b = self._terms_c(q, qd)  # type: ignore[misc]
        S = self._S
        assert S is not None
        if not self._in_buffer:  # the state the component forms (reset_c) left
            S[_DELTA] = self._delta_c
            S[_U0] = self._u0_prev
            self._in_buffer = True
        S[_TAU] = tau_held
        KERNELS.get()[1](self._L, disc_a[0], disc_a[1], M, nle, b, C, va, S)
        d_hat_a = S[_DHAT]
        d_hat = tuple(d_hat_a.tolist())
        self._estimate_a = (d_hat, d_hat_a)
        return d_hat

    def estimate_array(self, d_hat: Vec) -> FloatArray:
        """``d_hat`` (an estimate this observer returned) as an array: the one the array
        path computed it from when it is the last one (a view of the buffer, valid until
        the next update), else a conversion."""
        hit = self._estimate_a
        if hit is not None and hit[0] is d_hat:
            return hit[1]
        return np.array(d_hat, dtype=float)

    # -- array form, generated from the component forms above --------------------------
    p = array_form(p_c)
    rhs = array_form(rhs_c)
    estimate = array_form(estimate_c)
    reset = array_form(reset_c)
    update = array_form(update_c)

    def set_gain(self, L: object, q: FloatArray | None = None,
                 qd: FloatArray | None = None, h_s: float | None = None) -> None:
        """Retune ``L`` live. With the latest sample ``(q, q̇)`` given, ``δ`` is re-based so
        that ``d̂`` does not jump (``p`` depends on L). With the sample period ``h_s`` the
        gain must also suit it (:func:`validate_observer_gain`). The old gain stays on
        error."""
        Lm = self._check_gain(L)
        if h_s is not None:
            validate_observer_gain(Lm, self.n, h_s)
        d_hat = None
        delta = self.delta
        if delta is not None and q is not None and qd is not None:
            d_hat = self.estimate(delta, q, qd)
        self.L = Lm
        if d_hat is not None and q is not None and qd is not None:
            self.reset(q, qd, d_hat)


#: ``d̂ = δ + p``, eq. (10), as ``_estimate_10(δ, p)`` (``add_c`` itself: no extra call).
_estimate_10 = add_c


def _zero_like(c: Any) -> Any:
    return 0.0 if isinstance(c, float) else np.zeros_like(c)
