"""The trajectory-tracking controller (TTC), paper Section V, eq. (20) as corrected.

``τ = C(q, q̇) + f(q, q̇) + g(q) - d̂ + M(q) (q̈_m - p1 ė - p2 e)``, ``e = q - q_m`` (20).

The printed ``- ḋ`` is a typo for ``- d̂`` (docs/equations.md):
only with ``d̂`` does substituting
(20) into (7) give ``ë + p1 ė + p2 e = M⁻¹(q) e_d`` (21). In "no observer" mode ``d̂ ≡ 0``.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from .jit import Kernels
from .linalg import Vec, add_c, array_form, clip_c, matvec_c, split, split_mat, sub_c
from .robot import RobotModel, component_form
from .validation import FloatArray, as_square, hurwitz_members, require_hurwitz, require_sampled


def error_system_matrix(p1: FloatArray, p2: FloatArray) -> FloatArray:
    """``A = [[0, I], [-p2, -p1]]`` of (22) for ``x = [e, ė]``, from (21); batched gains
    ``(..., n, n)`` (broadcast together) give ``(..., 2n, 2n)``.

    The paper prints ``[-p1, -p2]``; that equals this only when ``p1 = p2``.
    """
    p1, p2 = np.broadcast_arrays(np.asarray(p1, dtype=float), np.asarray(p2, dtype=float))
    n = p1.shape[-1]
    A = np.zeros(p1.shape[:-2] + (2 * n, 2 * n))
    A[..., :n, n:] = np.eye(n)
    A[..., n:, :n] = -p2
    A[..., n:, n:] = -p1
    return A


def validate_tracking_gains(p1: object, p2: object, n: int, h_s: float | None = None
                            ) -> tuple[FloatArray, FloatArray]:
    """Return ``(p1, p2)`` as ``(n, n)`` arrays after checking that A of (22) is Hurwitz
    and, with the sample period ``h_s``, that its poles are slow enough for it
    (:func:`~.validation.require_sampled`)."""
    P1 = as_square(p1, n, 'p1')
    P2 = as_square(p2, n, 'p2')
    A = error_system_matrix(P1, P2)
    require_hurwitz(A, 'A = [[0, I], [-p2, -p1]] (TTC gains, eq. 22)')
    if h_s is not None:
        require_sampled(A, h_s, 'A = [[0, I], [-p2, -p1]] (TTC gains, eq. 22)')
    return P1, P2


def _torque_kernel(M: Any, nle: Any, b: Any, q: Any, v: Any, q_m: Any, qd_m: Any,
                   qdd_m: Any, p1: Any, p2: Any, d_hat: Any, use_d: bool, out: Any) -> None:
    # (20) on arrays, one URDF arm: τ = (C + f + g + M(q) (q̈_m - p1 ė - p2 e)) - d̂ with
    # e = q - q_m, C + f + g = n + b ⊙ q̇ (Pinocchio's non-linear effects n, friction b);
    # the scratch for q̈_m - p1 ė - p2 e is out[n:].
    n = v.shape[0]
    for i in range(n):
        x = 0.0
        y = 0.0
        for j in range(n):
            x = x + p1[i, j] * (v[j] - qd_m[j])
            y = y + p2[i, j] * (q[j] - q_m[j])
        out[n + i] = (qdd_m[i] - x) - y
    for i in range(n):
        x = 0.0
        for j in range(n):
            x = x + M[i, j] * out[n + j]
        t = (nle[i] + b[i] * v[i]) + x
        if use_d:
            t = t - d_hat[i]
        out[i] = t


#: The controller's kernel (core/jit.py): ``(_torque_kernel,)``.
KERNELS = Kernels((_torque_kernel,))


class TrajectoryTrackingController:
    """TTC (20) for any n-joint model.

    :param model: the *nominal* model of the slave.
    :param p1: velocity-error gain ``(n, n)`` (or a batch ``(..., n, n)``).
    :param p2: position-error gain ``(n, n)``.
    :param use_observer: False is the paper's "without observer" case: ``d̂ ≡ 0``.
    :param torque_limit_Nm: optional symmetric per-joint limit ``(n,)``; None for none.
    """

    def __init__(self, model: RobotModel, p1: object, p2: object, *, use_observer: bool = True,
                 torque_limit_Nm: object | None = None) -> None:
        self.model = model
        self.n = model.n
        self._mass_matrix_c = component_form(model, 'mass_matrix')
        self._bias_c = component_form(model, 'bias')
        # One URDF arm (A = I): M, n = C q̇ + g and the friction b as arrays, shared with the
        # observer's call at the same sample (UrdfArm.state_terms_c), (20) in _torque_kernel;
        # None: the component forms.
        self._terms_c = (getattr(model, 'state_terms_c', None)
                         if getattr(model, 'array_stage_ready', False) else None)
        self.set_gains(p1, p2)
        self._out = np.zeros(2 * self.n)  # the array path's τ and scratch
        self.use_observer = use_observer
        self.torque_limit = (None if torque_limit_Nm is None
                             else np.asarray(torque_limit_Nm, dtype=float))

    @property
    def takes_arrays(self) -> bool:
        """True when :meth:`torque_c` runs on arrays for one arm (a URDF arm, ``A = I``):
        the master's signals and ``d̂`` may then be handed over as arrays."""
        return self._terms_c is not None and self.p1.ndim == 2 and self.p2.ndim == 2

    @property
    def torque_limit(self) -> FloatArray | None:
        """Symmetric per-joint limit ``(n,)``, N m; None for none."""
        return self._torque_limit

    @torque_limit.setter
    def torque_limit(self, value: FloatArray | None) -> None:
        self._torque_limit = value
        self._limit_c = None if value is None else split(np.asarray(value, dtype=float))

    def _check(self, p1: object, p2: object) -> tuple[FloatArray, FloatArray]:
        P1 = np.asarray(p1, dtype=float)
        P2 = np.asarray(p2, dtype=float)
        if P1.ndim > 2 or P2.ndim > 2:  # batched gains
            B1, B2 = np.broadcast_arrays(P1, P2)
            n = self.n
            F1, F2 = B1.reshape(-1, n, n), B2.reshape(-1, n, n)
            if hurwitz_members(error_system_matrix(F1, F2)).all():
                return P1, P2  # all valid: one batched eigvals instead of B calls
            for a, b in zip(F1, F2):
                validate_tracking_gains(a, b, self.n)
            return P1, P2
        return validate_tracking_gains(P1, P2, self.n)

    def set_gains(self, p1: object, p2: object) -> None:
        """Retune live; the old gains stay if the new ones are invalid."""
        self.p1, self.p2 = self._check(p1, p2)
        # Component form (see :mod:`.linalg`) of the gains, for :meth:`torque_c`.
        self._p1c, self._p2c = split_mat(self.p1), split_mat(self.p2)

    def torque_c(self, q: Vec, qd: Vec, q_m: Vec | FloatArray, qd_m: Vec | FloatArray,
                 qdd_m: Vec | FloatArray, d_hat: Vec | FloatArray | None) -> Vec:
        """``τ = C + f + g - d̂ + M(q) (q̈_m - p1 ė - p2 e)``, ``e = q - q_m``, eq. (20), N m;
        clipped to the torque limit if one is set.

        :param q, qd: slave position (rad) and velocity (rad/s), ``(..., n)``.
        :param q_m, qd_m, qdd_m: master position, velocity, acceleration (rad/s²).
        :param d_hat: the NDOB estimate, N m; ignored (``d̂ ≡ 0``) without the observer.

        For one URDF arm the master's signals and ``d̂`` may also be arrays (the offline
        loop hands over those the master and the observer hold): the array path's
        products are the same either way, so is the result, bit for bit.
        """
        if self._terms_c is not None and type(q[0]) is float and self.p1.ndim == 2 \
                and self.p2.ndim == 2:
            # the same formula on arrays (one URDF arm), in the kernel; tuples of the
            # master's signals are converted once
            qa, va, M, nle, _, b = self._terms_c(q, qd)
            use_d = self.use_observer and d_hat is not None
            out = self._out
            KERNELS.get()[0](M, nle, b, qa, va, _array(q_m), _array(qd_m), _array(qdd_m),
                             self.p1, self.p2, _array(d_hat) if use_d else out, use_d, out)
            tau = tuple(out[:self.n].tolist())
        else:
            q_m, qd_m, qdd_m = cast(Vec, q_m), cast(Vec, qd_m), cast(Vec, qdd_m)
            e = sub_c(q, q_m)
            ed = sub_c(qd, qd_m)
            v = sub_c(sub_c(qdd_m, matvec_c(self._p1c, ed)), matvec_c(self._p2c, e))
            tau = add_c(self._bias_c(q, qd), matvec_c(self._mass_matrix_c(q), v))
            if self.use_observer and d_hat is not None:
                tau = sub_c(tau, cast(Vec, d_hat))
        if self._limit_c is not None:
            tau = clip_c(tau, self._limit_c)
        return tau

    torque = array_form(torque_c)


def _array(v: Any) -> FloatArray:
    return v if type(v) is np.ndarray else np.array(v, dtype=float)
