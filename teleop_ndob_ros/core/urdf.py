"""Any serial arm from a URDF: a :class:`~teleop_ndob_ros.core.robot.RobotModel` on Pinocchio.

Pinocchio does the rigid-body algebra (it is imported on first use, so
``import teleop_ndob_ros.core`` stays light); this module only maps its joint space onto the
model's coordinates ``q`` and adds the viscous friction and the payload::

    θ = A q                        URDF joint angles of the controlled joints (Pinocchio order)
    M(q)       = Aᵀ M_θ(θ) A                       CRBA
    C(q, q̇)    = Aᵀ (n_θ(θ, θ̇) - g_θ(θ))           non-linear effects minus gravity
    g(q)       = Aᵀ g_θ(θ)                          generalised gravity
    f(q, q̇)    = Aᵀ (b ⊙ θ̇)                         viscous friction at the joints
    Ṁ(q, q̇) q̇  = Aᵀ (C_θ + C_θᵀ) θ̇                  Coriolis matrix, Ṁ_θ = C_θ + C_θᵀ
    J(q)       = J_θ(θ) A                           frame Jacobian, LOCAL_WORLD_ALIGNED rows

``A`` is a permutation (``joints`` in any order) or, with ``angles='absolute'``, the
permuted difference operator ``θ_i = q_i - q_{i-1}``: the paper's Section VI arm measures each
link's angle from the x axis (docs/equations.md, errata (44)), a URDF measures it from the previous
link. Every joint not in ``joints`` is locked at a given value by
``pinocchio.buildReducedModel``; a payload is a rigid inertia appended at a frame with
``Model.appendBodyToJoint``.

Longer than 400 lines because one class holds three views of the same Pinocchio model that
must stay together: construction and validation (joints, locked joints, frames, payload,
limits), the array and component forms of the :class:`RobotModel` interface, and the
one-arm array paths the loop's RK4 stages, observer and controller call per sample
(:meth:`UrdfArm.state_terms_c`; the RK4 stages' in core/stacked_rk4.py); splitting them would
spread the model/data pair and its caches across modules.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CoreError
from .linalg import Mat, Vec, join, split, split_mat
from .validation import FloatArray

#: The rows of the end-effector frame's LOCAL_WORLD_ALIGNED Jacobian ``[v; ω]`` the human
#: force acts through: a force along the position axes, ``'wrench'`` a 6-vector ``[F; τ]``
#: (N, N m) at the frame, ``'joint'`` no Jacobian at all: joint torques, ``J = I``.
TASK_AXES: dict[str, tuple[int, ...]] = {
    'xyz': (0, 1, 2), 'xy': (0, 1), 'xz': (0, 2), 'yz': (1, 2),
    'wrench': (0, 1, 2, 3, 4, 5), 'joint': ()}
ANGLE_CONVENTIONS = ('relative', 'absolute')
#: How :meth:`UrdfArm.min_inertia_eigenvalue` samples the joint space.
INERTIA_SAMPLES = 2000
#: The caveat printed with every bound built on the sampled inertia (``bound``, docs).
SAMPLING_NOTE = (f'URDF arm: mu and the largest eigenvalue of M are the extremes over '
                 f'{INERTIA_SAMPLES} configurations drawn uniformly (seed 0) within the URDF '
                 'joint limits (+-pi where it gives none); a sampled extreme can miss the '
                 'true one, so (36) is an estimate, not a guarantee')


class UrdfError(CoreError):
    """A URDF cannot be loaded or does not fit the requested model (joint, frame, value).

    ``key`` names the :class:`UrdfArm` argument at fault (``'urdf'``, ``'joints'``,
    ``'locked_values'``, ``'ee_frame'`` ...), for a configuration layer to name its key.
    """

    def __init__(self, message: str, key: str = 'urdf') -> None:
        super().__init__(message)
        self.key = key


_PIN: Any = None


def _pin() -> Any:
    global _PIN
    if _PIN is None:  # imported on first use, then kept: the loop calls this per stage
        import pinocchio

        _PIN = pinocchio
    return _PIN


class UrdfArm:
    """A serial arm from a URDF, with Pinocchio's algorithms (see the module docstring).

    :param path: the URDF file.
    :param joints: controlled joints, in the order of ``q``; None: every joint of the URDF
        that is not in ``locked``.
    :param locked: value (rad or m) per locked joint; a joint neither controlled nor listed is
        locked at Pinocchio's neutral configuration. Each value must be within the joint's
        limits.
    :param ee_frame: the end-effector frame (forward kinematics, Jacobian, human force);
        None: the URDF's last frame.
    :param payload_kg: point mass rigidly attached at ``payload_frame`` (default: the
        end-effector), offset by ``payload_offset_m`` in that frame.
    :param payload_inertia_kgm2: its rotational inertia about its centre, ``(3, 3)``.
    :param gravity_mps2: gravity vector in the URDF's world frame, m/s².
    :param friction_Nms_per_rad: viscous friction per controlled joint (order of ``joints``);
        None: the URDF's ``<dynamics damping>``.
    :param angles: ``'relative'`` (URDF joint angles) or ``'absolute'`` (planar arms with
        parallel axes: link angles from the base's x axis, as the paper's (37)-(44)).
    :param task_axes: what the human force is (:data:`TASK_AXES`): a force along ``'xyz'``
        or a plane's axes, a 6-vector ``'wrench'``, or ``'joint'`` torques.
    :raises UrdfError: naming the file, joint, frame or value that is wrong.
    """

    #: A batch (array components) loops over its members here, one Pinocchio call each, so
    #: :func:`~teleop_ndob_ros.core.batch.simulate_batch` runs the members one by one.
    loops_over_batch = True

    def __init__(self, path: str | Path, *, joints: Sequence[str] | None = None,
                 locked: Mapping[str, float] | None = None, ee_frame: str | None = None,
                 payload_kg: float = 0.0, payload_frame: str | None = None,
                 payload_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                 payload_inertia_kgm2: FloatArray | None = None,
                 gravity_mps2: Sequence[float] = (0.0, 0.0, -9.81),
                 friction_Nms_per_rad: Sequence[float] | None = None,
                 angles: str = 'relative', task_axes: str = 'xyz') -> None:
        pin = _pin()
        self.path = Path(path)
        if angles not in ANGLE_CONVENTIONS:
            raise UrdfError(f'angles: expected one of {list(ANGLE_CONVENTIONS)}, got {angles!r}',
                            'angles')
        if task_axes not in TASK_AXES:
            raise UrdfError(f'task_axes: expected one of {list(TASK_AXES)}, got {task_axes!r}',
                            'task_axes')
        full = self._load(pin, self.path)
        names = [full.names[i] for i in range(1, full.njoints)]
        for i in range(1, full.njoints):
            j = full.joints[i]
            if j.nq != 1 or j.nv != 1:
                raise UrdfError(
                    f'{self.path}: joint {full.names[i]!r} ({j.shortname()}) has nq = {j.nq}, '
                    f'nv = {j.nv}; expected 1-DoF revolute or prismatic joints (a continuous '
                    'joint has nq = 2: lock it, or make it revolute with limits)')
        locked = dict(locked or {})
        controlled = ([j for j in names if j not in locked] if joints is None
                      else list(joints))
        if not controlled:
            raise UrdfError(f'{self.path}: joints: expected at least one joint, got none',
                            'joints')
        for name in controlled:
            if name not in names:
                raise UrdfError(f'{self.path}: joint {name!r} is not in the URDF; its joints '
                                f'are {names}', 'joints')
        if len(set(controlled)) != len(controlled):
            raise UrdfError(f'joints: expected distinct names, got {controlled}', 'joints')
        for name in locked:
            if name not in names:
                raise UrdfError(f'{self.path}: locked joint {name!r} is not in the URDF; its '
                                f'joints are {names}', 'locked_joints')
            if name in controlled:
                raise UrdfError(f'locked joint {name!r} is also a controlled joint',
                                'locked_joints')
        lo_full, hi_full = self._position_limits(full)
        q_ref = pin.neutral(full)
        to_lock = []
        self.locked: dict[str, float] = {}
        for i, name in enumerate(names, start=1):
            if name in controlled:
                continue
            idx = full.joints[i].idx_q
            value = float(locked.get(name, q_ref[idx]))
            if not lo_full[idx] <= value <= hi_full[idx]:
                raise UrdfError(
                    f'locked joint {name!r} = {value}: expected a value within its limits '
                    f'[{lo_full[idx]}, {hi_full[idx]}]', 'locked_values')
            q_ref[idx] = value
            to_lock.append(i)
            self.locked[name] = value
        model = pin.buildReducedModel(full, to_lock, q_ref) if to_lock else full
        self.n = n = model.nv
        pin_order = [model.names[i] for i in range(1, model.njoints)]
        self.joint_names: tuple[str, ...] = tuple(controlled)
        self.urdf_joint_names: tuple[str, ...] = tuple(names)
        # A = P D: D differences absolute angles, P reorders the user's joints into Pinocchio's.
        P = np.zeros((n, n))
        for k, name in enumerate(controlled):
            P[pin_order.index(name), k] = 1.0
        D = np.eye(n)
        if angles == 'absolute':
            D -= np.eye(n, k=-1)
        self.angles = angles
        self.A = P @ D
        self._identity = bool(np.array_equal(self.A, np.eye(n)))
        self._A_inv = np.linalg.inv(self.A)
        self._A_inv_T = np.ascontiguousarray(self._A_inv.T)
        self._perm = np.array([pin_order.index(name) for name in controlled])

        def frame_id(name: str, what: str, key: str) -> int:
            if not model.existFrame(name):
                frames = [f.name for f in model.frames]
                raise UrdfError(f'{self.path}: {what} {name!r} is not a frame of the model; '
                                f'its frames are {frames}', key)
            return int(model.getFrameId(name))

        self.ee_frame = ee_frame or model.frames[len(model.frames) - 1].name
        self._ee = frame_id(self.ee_frame, 'end-effector frame', 'ee_frame')
        self.payload_kg = float(payload_kg)
        self.payload_frame = payload_frame or self.ee_frame
        inertia = (np.zeros((3, 3)) if payload_inertia_kgm2 is None
                   else np.asarray(payload_inertia_kgm2, dtype=float))
        if self.payload_kg < 0.0 or not math.isfinite(self.payload_kg):
            raise UrdfError(f'payload_kg = {payload_kg}: expected a finite value >= 0',
                            'payload_kg')
        if self.payload_kg > 0.0 or np.any(inertia != 0.0):
            frame = model.frames[frame_id(self.payload_frame, 'payload frame', 'payload_frame')]
            offset = pin.SE3(np.eye(3), np.asarray(payload_offset_m, dtype=float).reshape(3))
            body = pin.Inertia(self.payload_kg, np.zeros(3), inertia)
            model.appendBodyToJoint(frame.parentJoint, body, frame.placement * offset)
        g = np.asarray(gravity_mps2, dtype=float).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise UrdfError(f'gravity_mps2 = {list(g)}: expected 3 finite values',
                            'gravity_mps2')
        model.gravity.linear = g
        self.gravity_mps2 = g
        self.model = model
        self.data = model.createData()
        if angles == 'absolute':
            self._check_parallel_axes(pin)
        b = (np.asarray(model.damping, dtype=float)[self._perm] if friction_Nms_per_rad is None
             else np.asarray(friction_Nms_per_rad, dtype=float).reshape(-1))
        if b.shape != (n,) or np.any(b < 0.0) or not np.all(np.isfinite(b)):
            raise UrdfError(f'friction_Nms_per_rad = {b.tolist()}: expected {n} finite values '
                            '>= 0, one per controlled joint', 'friction_Nms_per_rad')
        self.friction_Nms_per_rad = b
        self._b_pin = np.zeros(n)
        self._b_pin[self._perm] = b
        self._has_friction = bool(np.any(b != 0.0))
        self.task_axes = task_axes
        #: components of the human force (:meth:`jacobian`'s rows)
        self.task_dim = n if task_axes == 'joint' else len(TASK_AXES[task_axes])
        rows = TASK_AXES[task_axes] if task_axes in ('xy', 'xz', 'yz') else (0, 1, 2)
        self._jrows: Any = slice(0, 6) if task_axes == 'wrench' else None
        # A slice where the rows are contiguous: a view, not a fancy-indexed copy.
        self._rows: Any = (slice(rows[0], rows[-1] + 1) if rows == tuple(
            range(rows[0], rows[-1] + 1)) else list(rows))
        self._last_c: Vec | None = None
        self._terms: tuple[Vec, Vec, Any] | None = None
        self._last_a: FloatArray | None = None
        lo, hi = self._position_limits(model)
        idx = np.array([model.joints[i].idx_q for i in range(1, model.njoints)])[self._perm]
        #: Limits of each controlled joint's own URDF coordinate (order of ``joints``);
        #: ±inf where the URDF gives none (lower >= upper, or effort/velocity <= 0).
        self.lower_limit = lo[idx]
        self.upper_limit = hi[idx]
        vel = np.asarray(model.velocityLimit, dtype=float)[self._perm]
        eff = np.asarray(model.effortLimit, dtype=float)[self._perm]
        self.velocity_limit = np.where(vel > 0.0, vel, np.inf)
        self.effort_limit = np.where(eff > 0.0, eff, np.inf)
        self._cache: dict[str, tuple[bytes, FloatArray]] = {}
        self._eig_range: tuple[float, float] | None = None

    # -- construction helpers ------------------------------------------------------------
    @staticmethod
    def _load(pin: Any, path: Path) -> Any:
        if not path.is_file():
            raise UrdfError(f'{path}: no such URDF file')
        try:
            return pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise UrdfError(f'{path}: Pinocchio cannot load it as a URDF: {exc}') from None

    @staticmethod
    def _position_limits(model: Any) -> tuple[FloatArray, FloatArray]:
        lo = np.array(model.lowerPositionLimit, dtype=float)
        hi = np.array(model.upperPositionLimit, dtype=float)
        absent = ~(lo < hi)  # a URDF placeholder such as lower = upper = 0
        lo[absent], hi[absent] = -np.inf, np.inf
        return lo, hi

    def _check_parallel_axes(self, pin: Any) -> None:
        # Absolute link angles are a linear map of the joint angles only when every axis is
        # parallel (a planar arm); checked at the neutral configuration.
        q = pin.neutral(self.model)
        pin.computeJointJacobians(self.model, self.data, q)
        Jw = pin.getJointJacobian(self.model, self.data, self.model.njoints - 1,
                                  pin.LOCAL_WORLD_ALIGNED)[3:]
        axes = Jw / np.linalg.norm(Jw, axis=0)
        if not np.allclose(np.abs(axes.T @ axes[:, 0]), 1.0, atol=1e-9):
            raise UrdfError(f'{self.path}: angles = absolute needs parallel joint axes (a '
                            f'planar arm); the axes are {axes.T.round(6).tolist()}',
                            'angles')

    def __repr__(self) -> str:
        return (f'UrdfArm({str(self.path)!r}, joints={list(self.joint_names)}, '
                f'ee_frame={self.ee_frame!r}, payload_kg={self.payload_kg}, '
                f'angles={self.angles!r})')

    # -- coordinates ----------------------------------------------------------------------
    def joint_angles(self, q: FloatArray) -> FloatArray:
        """The URDF coordinate of each controlled joint, order of ``joints`` (rad or m)."""
        theta = np.asarray(q, dtype=float) @ self.A.T
        out = np.empty_like(theta)
        out[..., :] = theta[..., self._perm]
        return out

    def q_from_joint_angles(self, theta: FloatArray) -> FloatArray:
        """The inverse of :meth:`joint_angles`."""
        theta = np.asarray(theta, dtype=float)
        th_pin = np.empty_like(theta)
        th_pin[..., self._perm] = theta
        return th_pin @ self._A_inv.T

    def _theta(self, q: FloatArray) -> FloatArray:
        return q if self._identity else self.A @ q

    def _to_q(self, f_theta: FloatArray) -> FloatArray:
        """A generalised force in θ to q: ``Aᵀ f``."""
        return f_theta if self._identity else self.A.T @ f_theta

    def _cached(self, name: str, key: bytes, compute: Any) -> FloatArray:
        # The observer and the controller evaluate the same sample: keep the last result of
        # each algorithm so a step computes each once.
        hit = self._cache.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]
        value = compute()
        self._cache[name] = (key, value)
        return value

    # -- one arm (q of shape (n,)) ------------------------------------------------------------
    def _M1(self, q: FloatArray) -> FloatArray:
        pin = _pin()

        def compute() -> FloatArray:
            M = np.array(pin.crba(self.model, self.data, self._theta(q)))
            return M if self._identity else self.A.T @ M @ self.A
        return self._cached('M', q.tobytes(), compute)

    def _nle1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        pin = _pin()
        return self._cached('nle', q.tobytes() + qd.tobytes(), lambda: np.array(
            pin.nonLinearEffects(self.model, self.data, self._theta(q), self._theta(qd))))

    def _g1(self, q: FloatArray) -> FloatArray:
        pin = _pin()
        return self._cached('g', q.tobytes(), lambda: np.array(
            pin.computeGeneralizedGravity(self.model, self.data, self._theta(q))))

    def _coriolis1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        return self._to_q(self._nle1(q, qd) - self._g1(q))

    def _friction1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        return self._to_q(self._b_pin * self._theta(qd))

    def _bias1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        nle = self._nle1(q, qd)
        if self._has_friction:
            nle = nle + self._b_pin * self._theta(qd)
        return self._to_q(nle)

    def _mdot_qd1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        pin = _pin()
        thd = self._theta(qd)
        C = pin.computeCoriolisMatrix(self.model, self.data, self._theta(q), thd)
        return self._to_q(C @ thd + C.T @ thd)

    def _ctqd1(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        pin = _pin()
        thd = self._theta(qd)
        C = pin.computeCoriolisMatrix(self.model, self.data, self._theta(q), thd)
        return self._to_q(C.T @ thd)

    def _fd1(self, q: FloatArray, qd: FloatArray, tau: FloatArray) -> FloatArray:
        pin = _pin()
        if self._identity:  # the common case, kept short: it runs at every RK4 stage
            if self._has_friction:
                tau = tau - self._b_pin * qd
            return np.array(pin.aba(self.model, self.data, q, qd, tau))
        th, thd = self._theta(q), self._theta(qd)
        tau_th = tau if self._identity else self._A_inv_T @ tau
        if self._has_friction:
            tau_th = tau_th - self._b_pin * thd
        thdd = np.array(pin.aba(self.model, self.data, th, thd, tau_th))
        return thdd if self._identity else self._A_inv @ thdd

    # -- one arm on arrays, URDF coordinates (A = I): the plant's fused RK4 stages -------
    @property
    def array_stage_ready(self) -> bool:
        """True when the array paths apply (core/stacked_rk4.py, :meth:`state_terms_c`;
        ``A = I``: ``q`` is the URDF's own joint vector, in Pinocchio's order)."""
        return self._identity

    def state_terms_c(self, q: Vec, qd: Vec) -> tuple[FloatArray, FloatArray, FloatArray,
                                                       FloatArray, FloatArray, FloatArray]:
        """``(q, q̇, M, n, C_θ, b)`` as arrays at one arm's sample, ``A = I``: CRBA, the
        non-linear effects ``n = C q̇ + g`` and Pinocchio's Coriolis matrix ``C_θ``, once per
        sample, and the friction coefficients ``b`` (zeros without friction): ``C + f + g =
        n + b ⊙ q̇`` and ``Ṁ q̇ = (C_θ + C_θᵀ) q̇`` are the observer's and controller's kernels'
        (core/ndob.py, core/ttc.py). The observer and the controller get the same component
        tuples of a sample: the second asks for them by identity (the tuples are held, so an
        identity cannot be reused while cached)."""
        hit = self._terms
        if hit is not None and hit[0] is q and hit[1] is qd:
            return hit[2]
        pin = _pin()
        m, d = self.model, self.data
        qa, va = np.array(q, dtype=float), np.array(qd, dtype=float)
        terms = (qa, va, pin.crba(m, d, qa), pin.nonLinearEffects(m, d, qa, va),
                 pin.computeCoriolisMatrix(m, d, qa, va), self._b_pin)
        self._terms = (q, qd, terms)
        return terms

    def _map_c(self, f: Any, *comps: Vec) -> FloatArray:
        # Component form (see :mod:`.linalg`) to arrays: a tuple of floats is one arm, array
        # components a batch.
        if all(type(c[0]) is float for c in comps):
            try:
                arrs = [np.array(c, dtype=float) for c in comps]
            except ValueError:  # floats mixed with batch arrays
                arrs = []
            if arrs and all(a.ndim == 1 for a in arrs):
                return f(*arrs)  # type: ignore[no-any-return]
        return self._map(f, *(join(c) for c in comps))

    def _vec_c(self, f: Any, *comps: Vec) -> Vec:
        r = self._map_c(f, *comps)
        return tuple(r.tolist()) if r.ndim == 1 else split(r)

    def _mat_c(self, f: Any, *comps: Vec) -> Mat:
        r = self._map_c(f, *comps)
        return tuple(map(tuple, r.tolist())) if r.ndim == 2 else split_mat(r)

    def _arr1(self, c: Vec) -> FloatArray | None:
        # One arm's components as an array, or None for a batch. Within a loop step the same
        # tuple reaches several methods (the Jacobian and the dynamics of one RK4 stage, the
        # observer and the controller of one sample): convert it once.
        if c is self._last_c:
            return self._last_a
        if type(c[0]) is not float:
            return None
        try:
            a = np.array(c, dtype=float)
        except ValueError:  # floats mixed with batch arrays
            return None
        if a.ndim != 1:
            return None
        self._last_c, self._last_a = c, a
        return a

    # Component forms: the loop (:func:`~teleop_ndob_ros.core.simulation.run_loop`) calls these.
    def mass_matrix_c(self, q: Vec) -> Mat:
        a = self._arr1(q)
        if a is not None:
            return tuple(map(tuple, self._M1(a).tolist()))
        return self._mat_c(self._M1, q)

    def coriolis_c(self, q: Vec, qd: Vec) -> Vec:
        return self._vec_c(self._coriolis1, q, qd)

    def friction_c(self, q: Vec, qd: Vec) -> Vec:
        return self._vec_c(self._friction1, q, qd)

    def gravity_c(self, q: Vec) -> Vec:
        return self._vec_c(lambda a: self._to_q(self._g1(a)), q)

    def mdot_qd_c(self, q: Vec, qd: Vec) -> Vec:
        a, b = self._arr1(q), self._arr1(qd)
        if a is not None and b is not None:
            return tuple(self._mdot_qd1(a, b).tolist())
        return self._vec_c(self._mdot_qd1, q, qd)

    def coriolis_transpose_qd_c(self, q: Vec, qd: Vec) -> Vec:
        return self._vec_c(self._ctqd1, q, qd)

    def bias_c(self, q: Vec, qd: Vec) -> Vec:
        a, b = self._arr1(q), self._arr1(qd)
        if a is not None and b is not None:
            return tuple(self._bias1(a, b).tolist())
        return self._vec_c(self._bias1, q, qd)

    def forward_dynamics_c(self, q: Vec, qd: Vec, tau: Vec) -> Vec:
        if self._identity and type(qd[0]) is float and type(tau[0]) is float:
            # one arm, URDF coordinates: the RK4 stages' path, straight to ABA
            a = self._arr1(q)
            if a is not None:
                v: FloatArray | None
                t: FloatArray | None
                try:
                    v, t = np.array(qd, dtype=float), np.array(tau, dtype=float)
                except ValueError:  # floats mixed with batch arrays
                    v = t = None
                if v is not None and t is not None and v.ndim == 1 and t.ndim == 1:
                    if self._has_friction:
                        t = t - self._b_pin * v
                    return tuple(_pin().aba(self.model, self.data, a, v, t).tolist())
        a, b = self._arr1(q), self._arr1(qd)
        if a is not None and b is not None and type(tau[0]) is float:
            try:
                t = np.array(tau, dtype=float)
            except ValueError:
                t = None
            if t is not None and t.ndim == 1:
                return tuple(self._fd1(a, b, t).tolist())
        return self._vec_c(self._fd1, q, qd, tau)

    def forward_kinematics_c(self, q: Vec) -> Vec:
        return self._vec_c(self._fk1, q)

    def jacobian_c(self, q: Vec) -> Mat:
        a = self._arr1(q)
        if a is not None:
            if self._identity and self._jrows is None and self.task_axes != 'joint':
                pin = _pin()  # the master's RK4 stages: no copy, straight to components
                J = pin.computeFrameJacobian(self.model, self.data, a, self._ee,
                                             pin.LOCAL_WORLD_ALIGNED)
                return tuple(map(tuple, J[self._rows].tolist()))
            return tuple(map(tuple, self._jacobian1(a).tolist()))
        return self._mat_c(self._jacobian1, q)

    def _wrench_jacobian1(self, q: FloatArray) -> FloatArray:
        pin = _pin()
        J = pin.computeFrameJacobian(self.model, self.data, self._theta(q), self._ee,
                                     pin.LOCAL_WORLD_ALIGNED)
        return J.copy() if self._identity else J @ self.A

    def wrench_jacobian(self, q: FloatArray) -> FloatArray:
        """The end-effector frame's 6 x n geometric Jacobian ``[J_v; J_ω]``
        (LOCAL_WORLD_ALIGNED) whatever ``task_axes`` is: ``Jᵀ [F; τ]`` is the joint torque of
        a wrench at the frame (an end-effector disturbance)."""
        return self._map(self._wrench_jacobian1, q)

    def wrench_jacobian_c(self, q: Vec) -> Mat:
        """:meth:`wrench_jacobian` in component form."""
        a = self._arr1(q)
        if a is not None:
            return tuple(map(tuple, self._wrench_jacobian1(a).tolist()))
        return self._mat_c(self._wrench_jacobian1, q)

    def _placement1(self, q: FloatArray) -> Any:
        pin = _pin()
        pin.forwardKinematics(self.model, self.data, self._theta(q))
        return pin.updateFramePlacement(self.model, self.data, self._ee)

    def _fk1(self, q: FloatArray) -> FloatArray:
        return np.array(self._placement1(q).translation)[self._rows]

    def _jacobian1(self, q: FloatArray) -> FloatArray:
        if self.task_axes == 'joint':
            return np.eye(self.n)
        pin = _pin()
        J = pin.computeFrameJacobian(self.model, self.data, self._theta(q), self._ee,
                                     pin.LOCAL_WORLD_ALIGNED)
        J = J[self._rows] if self._jrows is None else J
        return J.copy() if self._identity else J @ self.A

    # -- the RobotModel interface (any leading batch shape) --------------------------------
    def _map(self, f: Any, *args: object) -> FloatArray:
        arrs = [np.asarray(a, dtype=float) for a in args]
        if all(a.ndim == 1 for a in arrs):
            return f(*arrs)  # type: ignore[no-any-return]
        batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
        arrs = [np.broadcast_to(a, batch + a.shape[-1:]) for a in arrs]
        first = f(*(a[(0,) * len(batch)] for a in arrs))
        out = np.empty(batch + first.shape)
        for idx in np.ndindex(*batch):
            out[idx] = f(*(np.ascontiguousarray(a[idx]) for a in arrs))
        return out

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """``M(q)`` by CRBA, ``(..., n, n)``."""
        return self._map(self._M1, q)

    def coriolis(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """``C(q, q̇)`` vector: non-linear effects minus gravity, ``(..., n)``."""
        return self._map(self._coriolis1, q, qd)

    def friction(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        return self._map(self._friction1, q, qd)

    def gravity(self, q: FloatArray) -> FloatArray:
        return self._map(lambda a: self._to_q(self._g1(a)), q)

    def mdot_qd(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """``Ṁ q̇ = (C + Cᵀ) q̇`` from Pinocchio's Coriolis matrix."""
        return self._map(self._mdot_qd1, q, qd)

    def bias(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        return self._map(self._bias1, q, qd)

    def coriolis_transpose_qd(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """``Cᵀ q̇ = Aᵀ C_θᵀ θ̇`` from Pinocchio's Coriolis matrix (:mod:`.momentum`)."""
        return self._map(self._ctqd1, q, qd)

    def forward_dynamics(self, q: FloatArray, qd: FloatArray, tau: FloatArray) -> FloatArray:
        """``q̈`` by the articulated-body algorithm (ABA), friction subtracted first."""
        return self._map(self._fd1, q, qd, tau)

    def forward_kinematics(self, q: FloatArray) -> FloatArray:
        """End-effector frame position (the ``task_axes`` rows; xyz for ``'wrench'`` and
        ``'joint'``), m."""
        return self._map(self._fk1, q)

    def jacobian(self, q: FloatArray) -> FloatArray:
        """The human force's input map: ``∂x/∂q`` of the end-effector frame origin's
        ``task_axes`` rows, ``(..., k, n)``; ``'wrench'``: the frame's 6 x n geometric
        Jacobian ``[J_v; J_ω]`` (LOCAL_WORLD_ALIGNED), so ``Jᵀ [F; τ]`` is the joint torque of
        a wrench at the frame; ``'joint'``: ``I`` (the force is a joint torque)."""
        return self._map(self._jacobian1, q)

    # -- energy, limits, bounds ---------------------------------------------------------
    def kinetic_energy(self, q: FloatArray, qd: FloatArray) -> float:
        """``½ q̇ᵀ M q̇`` (Pinocchio), J."""
        pin = _pin()
        return float(pin.computeKineticEnergy(self.model, self.data,
                                              self._theta(np.asarray(q, dtype=float)),
                                              self._theta(np.asarray(qd, dtype=float))))

    def potential_energy(self, q: FloatArray) -> float:
        """Gravitational potential energy (Pinocchio), J."""
        pin = _pin()
        return float(pin.computePotentialEnergy(self.model, self.data,
                                                self._theta(np.asarray(q, dtype=float))))

    def sample_configurations(self, count: int, *, seed: int = 0) -> FloatArray:
        """``count`` configurations ``q`` drawn uniformly within the joint limits (±π where
        the URDF gives none), seeded; the joint space the bounds are sampled over."""
        lo = np.where(np.isfinite(self.lower_limit), self.lower_limit, -math.pi)
        hi = np.where(np.isfinite(self.upper_limit), self.upper_limit, math.pi)
        theta = np.random.default_rng(seed).uniform(lo, hi, size=(count, self.n))
        return self.q_from_joint_angles(theta)

    def inertia_eigenvalue_range(self) -> tuple[float, float]:
        """``(μ, m̄)``: the smallest and largest eigenvalue of ``M(q)`` (so ``μ ≤ ‖M‖ ≤ m̄``,
        ``‖M⁻¹‖ ≤ 1/μ``) over the :data:`INERTIA_SAMPLES` seeded uniform samples of
        :meth:`sample_configurations`, an estimate (see :data:`SAMPLING_NOTE`)."""
        if self._eig_range is None:
            lam = np.array([np.linalg.eigvalsh(self._M1(q))[[0, -1]]
                            for q in self.sample_configurations(INERTIA_SAMPLES)])
            self._eig_range = (float(lam[:, 0].min()), float(lam[:, 1].max()))
        return self._eig_range

    def max_wrench_jacobian_norm(self) -> float:
        """``max_q ‖J(q)‖₂`` of :meth:`wrench_jacobian` over the same samples (m, or 1 for
        the angular rows), for the rate of an end-effector wrench disturbance."""
        return float(max(np.linalg.norm(self._wrench_jacobian1(q), 2)
                         for q in self.sample_configurations(INERTIA_SAMPLES)))

    def min_inertia_eigenvalue(self) -> float:
        """``μ ≈ min_q λ_min(M(q))`` over :data:`INERTIA_SAMPLES` seeded uniform samples of
        the joint limits (:meth:`sample_configurations`). A sampled minimum can exceed the
        true one, so bounds built on it are estimates, not guarantees."""
        return self.inertia_eigenvalue_range()[0]
