"""The generalized momentum observer (De Luca, Albu-Schäffer, Haddadin, Hirzinger 2006,
"Collision detection and safe reaction with the DLR-III lightweight manipulator arm",
IROS; De Luca & Mattone 2003, ICRA), beside the NDOB on the same inputs ``(q, q̇, τ)``.

For ``M(q) q̈ + C(q, q̇) q̇ + f + g = τ + d`` (7) the generalized momentum ``p = M(q) q̇``
obeys ``ṗ = τ + Cᵀ(q, q̇) q̇ - f - g + d`` (from ``Ṁ = C + Cᵀ``), so with no acceleration::

    r(t) = K_O (p(t) - ∫₀ᵗ (τ + Cᵀ q̇ - f - g + r) ds - p(0))              (DL 2006, eq. 5)
    ṙ    = K_O (d - r)       (K_O = diag(k_i) > 0: each joint a first-order filter of d)

so the error ``e = d - r`` obeys ``ė = -K_O e + ḋ``: the NDOB's (16) with ``L = K_O``. The
counterpart of the NDOB's ISS bound (19) is the same scalar statement per joint:
``|e_i(t)| ≤ e^{-k_i t} |e_i(0)| + sup|ḋ_i| / k_i`` (a first-order filter's input-to-state
gain ``1/k_i``; no ``μ`` or ``‖L‖`` enters, because the observer's state is the momentum,
not a velocity).

``Cᵀ q̇`` (:func:`coriolis_transpose_qd`): the model's own ``coriolis_transpose_qd`` when it
has one (:class:`~.robot.TwoLinkArm` analytically, :class:`~.urdf.UrdfArm` from Pinocchio's
Coriolis matrix), else ``Ṁ q̇ - C(q, q̇) q̇`` (exact for the Christoffel factorisation).

Discrete update, the NDOB's scheme (:mod:`.ndob`): with ``z = p(0) + ∫(…)``, ``r = K_O (p - z)``
and ``ż = -K_O z + (K_O p + β) + τ`` (``β = Cᵀ q̇ - f - g``) is linear in ``z``; over one period
``h`` with ``τ`` held::

    z_{k+1} = Φ z_k + Γ ((u(q_k, q̇_k) + u(q_{k+1}, q̇_{k+1})) / 2 + τ_k),   u = K_O p + β
    Φ = e^{-K_O h},  Γ = (1 - e^{-K_O h}) / K_O                (diagonal: per joint)
    r_{k+1} = K_O (p_{k+1} - z_{k+1})

Mapping ``δ = -K_O z`` turns this into the NDOB's update (15) with ``L = K_O``, ``r(q) = 0``
term by term: the two discrete observers agree to rounding when ``Cᵀ q̇`` and the NDOB's
``Ṁ q̇ - C`` agree (a cross-check of both, ``test/test_core_momentum.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import CoreError, OutOfRangeError
from .linalg import Vec, array_form, join, matvec_c, sub_c
from .robot import RobotModel, component_form
from .validation import FloatArray

#: The observer choices of the ``ndob`` node and the offline loop.
OBSERVERS = ('ndob', 'momentum', 'both')


def coriolis_transpose_qd(model: RobotModel, q: FloatArray, qd: FloatArray) -> FloatArray:
    """``C(q, q̇)ᵀ q̇``, N m: the model's ``coriolis_transpose_qd`` when it has one, else
    ``Ṁ q̇ - C(q, q̇) q̇`` (``Ṁ = C + Cᵀ``)."""
    own = getattr(model, 'coriolis_transpose_qd', None)
    if own is not None:
        return np.asarray(own(q, qd), dtype=float)
    return np.asarray(model.mdot_qd(q, qd), dtype=float) - np.asarray(model.coriolis(q, qd),
                                                                        dtype=float)


class MomentumObserver:
    """Generalized momentum observer (module docstring) for one n-joint arm, in component
    form (:mod:`.linalg`: floats for one arm, arrays for a batch) with the array API beside.

    :param model: the nominal model of the observed arm.
    :param K_O: gain, 1/s: a scalar or ``(n,)`` per joint (the diagonal of ``K_O``), > 0.
    """

    def __init__(self, model: RobotModel, K_O: object) -> None:
        self.model = model
        self.n = n = model.n
        k = np.broadcast_to(np.asarray(K_O, dtype=float), (n,)).copy()
        if not np.isfinite(k).all() or (k <= 0.0).any():
            raise OutOfRangeError(f'K_O = {k.tolist()}: expected {n} finite gains > 0 (1/s)')
        self.K_O = k
        self._k: Vec = tuple(float(x) for x in k)
        self._mass_matrix_c = component_form(model, 'mass_matrix')
        self._friction_c = component_form(model, 'friction')
        self._gravity_c = component_form(model, 'gravity')
        own = hasattr(model, 'coriolis_transpose_qd')
        self._ctqd_c = (component_form(model, 'coriolis_transpose_qd') if own else None)
        self._mdot_qd_c = component_form(model, 'mdot_qd')
        self._coriolis_c = component_form(model, 'coriolis')
        self._z: Vec | None = None
        self._u_prev: Vec | None = None
        self._disc_h = math.nan  # the period the last Φ, Γ were computed for
        self._disc: tuple[Vec, Vec] = ((), ())

    def momentum_c(self, q: Vec, qd: Vec) -> Vec:
        """``p = M(q) q̇``, kg m²/s."""
        return matvec_c(self._mass_matrix_c(q), qd)

    def _u_c(self, q: Vec, qd: Vec) -> tuple[Vec, Vec]:
        # u = K_O p + Cᵀq̇ - f - g, the input of ż without τ (module docstring).
        p = self.momentum_c(q, qd)
        ctqd = (self._ctqd_c(q, qd) if self._ctqd_c is not None
                else sub_c(self._mdot_qd_c(q, qd), self._coriolis_c(q, qd)))
        beta = sub_c(sub_c(ctqd, self._friction_c(q, qd)), self._gravity_c(q))
        return tuple([k * a + b for k, a, b in zip(self._k, p, beta)]), p

    def reset_c(self, q: Vec, qd: Vec, r0: Vec | None = None) -> Vec:
        """Start at sample ``(q, q̇)`` with estimate ``r0`` (default 0), N m."""
        u, p = self._u_c(q, qd)
        r = tuple([0.0 * a for a in p]) if r0 is None else r0
        self._z = tuple([a - b / k for a, b, k in zip(p, r, self._k)])  # r = K_O (p - z)
        self._u_prev = u
        return tuple([b + 0.0 * a for a, b in zip(p, r)])

    @property
    def initialized(self) -> bool:
        return self._z is not None

    def update_c(self, q: Vec, qd: Vec, tau_held: Vec, h_s: float) -> Vec:
        """Advance one period ``h_s`` (``τ`` held over it) and return ``r`` at the new
        sample, N m (module docstring)."""
        if self._z is None or self._u_prev is None:
            raise CoreError('MomentumObserver.update before reset: call reset() first')
        if h_s != self._disc_h:  # one entry: a realtime stream's every h differs
            if not (h_s > 0.0 and math.isfinite(h_s)):
                raise OutOfRangeError(f'h_s = {h_s}: expected a finite period > 0 s')
            self._disc = (tuple([math.exp(-k * h_s) for k in self._k]),
                          tuple([-math.expm1(-k * h_s) / k for k in self._k]))
            self._disc_h = h_s
        Phi, Gamma = self._disc
        u, p = self._u_c(q, qd)
        self._z = tuple([f * z + g * (0.5 * (a + b) + t) for f, z, g, a, b, t in
                         zip(Phi, self._z, Gamma, self._u_prev, u, tau_held)])
        self._u_prev = u
        return tuple([k * (a - z) for k, a, z in zip(self._k, p, self._z)])

    momentum = array_form(momentum_c)
    reset = array_form(reset_c)
    update = array_form(update_c)

    def iss_bound(self, e0: FloatArray, ddot_sup: FloatArray, t_s: float) -> FloatArray:
        """The per-joint bound ``e^{-k t} |e(0)| + sup|ḋ| / k`` (module docstring), N m."""
        return (np.exp(-self.K_O * t_s) * np.abs(e0)  # type: ignore[no-any-return]
                + np.asarray(ddot_sup, dtype=float) / self.K_O)


def resolve_estimates(observer: str, used: str = '', felt: str = '') -> tuple[str, str]:
    """The estimates ``(used, felt)`` for ``observer`` (:data:`OBSERVERS`): ``''`` for
    ``used`` is the NDOB when it runs, else the momentum observer; ``''`` for ``felt`` is
    ``used``. Each must name an observer that runs."""
    if observer not in OBSERVERS:
        raise OutOfRangeError(f'observer = {observer!r}: expected one of {OBSERVERS}')
    running = ('ndob', 'momentum') if observer == 'both' else (observer,)
    used = used or running[0]
    felt = felt or used
    for name, value in (('estimate_used', used), ('feedback_estimate', felt)):
        if value not in running:
            raise OutOfRangeError(f'{name} = {value!r}: expected one of the observers that '
                                  f'run with observer = {observer!r}, {list(running)}')
    return used, felt


class ObserverSet:
    """The NDOB, the momentum observer or both on the same samples, for the loop: the
    ``reset_c`` / ``update_c`` of :class:`~.ndob.NonlinearDisturbanceObserver`, returning
    the estimate named by ``used`` and keeping every estimate in :attr:`history`
    (``{'ndob': [...], 'momentum': [...]}``, one array per sample). One arm (float
    components) only.

    :param ndob: the NDOB, or None with ``observer='momentum'``.
    :param momentum: the momentum observer, or None with ``observer='ndob'``.
    :param used: ``'ndob'`` or ``'momentum'``: the estimate the loop gets (the TTC cancels).
    :param felt: the estimate the master feels (:attr:`felt`); None: ``used``.
    :param keep_history: keep every estimate in :attr:`history` (a node keeps only
        :attr:`last`).
    """

    def __init__(self, ndob: Any, momentum: MomentumObserver | None, used: str, *,
                 felt: str | None = None, keep_history: bool = True) -> None:
        members = {'ndob': ndob, 'momentum': momentum}
        running = [k for k, v in members.items() if v is not None]
        felt = used if felt is None else felt
        for name, value in (('estimate_used', used), ('feedback_estimate', felt)):
            if value not in running:
                raise OutOfRangeError(f'{name} = {value!r}: expected one of the observers '
                                      f'that run, {running}')
        self.members = {k: v for k, v in members.items() if v is not None}
        self.used = used
        self.felt_name = felt
        self._keep = keep_history
        self.history: dict[str, list[FloatArray]] = {k: [] for k in self.members}
        #: every member's estimate at the last sample (components), N m
        self.last: dict[str, Vec] = {}

    def _pick(self, values: dict[str, Vec]) -> Vec:
        if self._keep:
            for k, v in values.items():
                self.history[k].append(join(v))
        self.last = values
        return values[self.used]

    @property
    def initialized(self) -> bool:
        return all(o.initialized for o in self.members.values())

    @property
    def felt(self) -> Vec:
        """The estimate the master feels at the last sample, N m (components)."""
        return self.last[self.felt_name]

    def reset_c(self, q: Vec, qd: Vec, keep: bool = False) -> Vec:
        """Start every member at ``(q, q̇)``, each from a zero estimate, or with ``keep``
        from its own last one (a restart after a gap: no jump)."""
        last = self.last if keep else {}
        return self._pick({k: o.reset_c(q, qd, last.get(k)) for k, o in self.members.items()})

    def update_c(self, q: Vec, qd: Vec, tau_held: Vec, h_s: float) -> Vec:
        return self._pick({k: o.update_c(q, qd, tau_held, h_s)
                           for k, o in self.members.items()})

    reset = array_form(reset_c)
    update = array_form(update_c)
