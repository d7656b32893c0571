"""Simulated arms: the master driven by the human force, the slave by τ + d(t).

Both ``master_sim`` / ``slave_sim`` nodes and the offline simulator step these objects, so a
lockstep graph run and ``teleop-ndob simulate`` execute the same arithmetic.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# Re-exported for the nodes that import them from here; the grid is their home.
from .grid import period_ns_for as period_ns_for
from .grid import sample_time_s as sample_time_s
from .integrators import rk4_hold
from .linalg import Mat, Vec, add_c, array_form, join, rmatvec_c, split
from .profiles import Profile, disturbance_at_c
from .robot import RobotModel, component_form
from .stacked_rk4 import Stack
from .validation import FloatArray, as_vector


def joint_torque_from_tip_force_c(jacobian_c: Callable[[Vec], Mat], q: Vec,
                                  force_N: Vec) -> Vec:
    """``τ = Jᵀ(q) F`` (paper Section VI: the master's motors give no torque), N m, given
    the model's component-form Jacobian: the one place this product is written."""
    return rmatvec_c(jacobian_c(q), force_N)


def joint_torque_from_tip_force(model: RobotModel, q: FloatArray,
                                force_N: FloatArray) -> FloatArray:
    """:func:`joint_torque_from_tip_force_c` on arrays ``q`` ``(..., n)``, ``F`` ``(..., 2)``."""
    return join(joint_torque_from_tip_force_c(component_form(model, 'jacobian'),
                                              split(np.asarray(q, dtype=float)),
                                              split(np.asarray(force_N, dtype=float))))


class SimulatedArm:
    """An arm integrated with RK4 over each period.

    The generalised force over a period is ``B(q) u(t) + d(t)``:

    * ``input_kind='torque'`` (the slave): ``u = τ``, held over the period (sample-and-hold,
      as a motor drive holds its command), ``B = I``;
    * ``input_kind='tip_force'`` (the master): ``u = F_H`` at the end-effector, ``B = Jᵀ(q)``
      evaluated at each RK4 stage. Given the next sample too, ``F_H`` is interpolated
      linearly across the period (first-order hold): the master is frictionless and its motion
      is chaotic, so a zero-order hold of the human force makes its trajectory drift from the
      continuous one within ~20 s at 1 kHz, a first-order hold only after ~45 s.
    * ``disturbance``: the optional ``d(t)`` (N m), evaluated at each RK4 stage's own time
      (and state, for an end-effector wrench: :class:`~.profiles.WrenchDisturbance`).

    :param model: the true plant.
    :param q0, qd0: initial state, rad and rad/s; ``(n,)`` or a batch ``(B, n)``.
    :param substeps: RK4 steps per period.
    :param disturbance: ``d(t)`` acting on the joints (N m), or None.
    :param input_kind: ``'torque'`` or ``'tip_force'``.
    """

    def __init__(self, model: RobotModel, q0: object, qd0: object, *, substeps: int = 1,
                 disturbance: Profile | None = None, input_kind: str = 'torque') -> None:
        if input_kind not in ('torque', 'tip_force'):
            raise ValueError(f"input_kind: expected 'torque' or 'tip_force', got {input_kind!r}")
        n = model.n
        self.model = model
        self.n = n
        self.substeps = int(substeps)
        self.disturbance = disturbance
        self.input_kind = input_kind
        q0a = np.asarray(q0, dtype=float)
        qd0a = np.asarray(qd0, dtype=float)
        if q0a.ndim <= 1 and qd0a.ndim <= 1:  # one arm; a batch (B, n) passes through
            q0a, qd0a = as_vector(q0a, n, 'q0'), as_vector(qd0a, n, 'qd0')
        self.x = np.concatenate(np.broadcast_arrays(q0a, qd0a), axis=-1)
        self._forward_dynamics_c = component_form(model, 'forward_dynamics')
        self._jacobian_c = component_form(model, 'jacobian')
        self._disturbance_c = None if disturbance is None else disturbance_at_c(disturbance)
        self._tip_force = input_kind == 'tip_force'
        #: An extra joint torque held over the next period on top of ``B u`` (the master's
        #: operator impedance and force feedback, :mod:`.bilateral`), N m; None: none.
        self.joint_torque_c: Vec | None = None
        # A URDF arm (A = I) steps on arrays (core/stacked_rk4.py): one ABA (and one
        # Jacobian) per RK4 stage straight from the state array, the arithmetic between them
        # in two kernel calls per stage.
        self._arrays = bool(getattr(model, 'array_stage_ready', False))
        # an end-effector wrench depends on q; a time profile does not
        self._disturbance_needs_q = hasattr(disturbance, 'value_at_c')
        # (state, t, u, q̈) of the last acceleration_c: the first RK4 stage of a step from there
        self._k1: tuple[Vec, float, Vec, FloatArray] | None = None
        self._stack: Stack | None = None  # this arm alone
        self._pair: tuple[SimulatedArm, Stack] | None = None  # this arm and the one after it
        self._xa: FloatArray | None = None
        self._xa_of: Vec | None = None
        self._qdd: tuple[Vec, FloatArray] | None = None  # the last acceleration_c, as array

    # The state lives in component form (floats for one arm, (B,) arrays for a batch);
    # ``x``, ``q`` and ``qd`` are array views of it for callers of the array API.
    @property
    def x(self) -> FloatArray:
        """State ``[q, q̇]``, ``(2n,)`` or ``(B, 2n)``, rad and rad/s."""
        return join(self.xc)

    @x.setter
    def x(self, value: FloatArray) -> None:
        a = np.array(value, dtype=float)
        self.xc: Vec = split(a)

    @property
    def q(self) -> FloatArray:
        return join(self.xc[:self.n])

    @property
    def qd(self) -> FloatArray:
        return join(self.xc[self.n:])

    def _joint_force_c(self, t: float, q: Vec, u: Vec) -> Vec:
        tau = u
        if self._tip_force:
            tau = joint_torque_from_tip_force_c(self._jacobian_c, q, u)
        if self.joint_torque_c is not None:
            tau = add_c(tau, self.joint_torque_c)
        if self._disturbance_c is not None:
            tau = add_c(tau, self._disturbance_c(t, q))
        return tau

    def disturbance_now_c(self, t: float) -> Vec:
        """``d`` at time ``t`` and the current configuration (an end-effector wrench
        depends on it, :class:`~.profiles.WrenchDisturbance`), component form."""
        assert self._disturbance_c is not None
        return self._disturbance_c(t, self.xc[:self.n])

    def disturbance_now(self, t: float) -> FloatArray:
        """:meth:`disturbance_now_c` as an array, N m."""
        return join(self.disturbance_now_c(t))

    def input_torque_c(self, u: Vec) -> Vec:
        """The joint torque the input alone applies at the current state, N m."""
        if self._tip_force:
            return joint_torque_from_tip_force_c(self._jacobian_c, self.xc[:self.n], u)
        return u

    def acceleration_c(self, t: float, u: Vec) -> Vec:
        """``q̈`` at the current state under input ``u`` (and ``d(t)``), rad/s², eq. (7)."""
        q, qd = self.xc[:self.n], self.xc[self.n:]
        if self._arrays and type(q[0]) is float:  # one URDF arm: the first stage of a step
            a = self._own_stack().acceleration(self._state_array(), t, u)
            # The next step_c from this state, time and input starts with this very stage.
            self._k1 = (self.xc, t, u, a)
            self._qdd = (tuple(a.tolist()), a)
            return self._qdd[0]
        return self._forward_dynamics_c(q, qd, self._joint_force_c(t, q, u))

    def step_c(self, t: float, u: Vec, period_s: float, u_next: Vec | None = None) -> None:
        """Advance from ``t`` to ``t + period_s`` (RK4): ``u`` held, or ramped linearly to
        ``u_next`` at the end of the period when that is given."""
        n = self.n
        if self._arrays and type(self.xc[0]) is float:
            x = self._own_stack().step((self._state_array(),), t, period_s, self.substeps,
                                       ((u, u_next),), (self._first_stage(t, u),))
            self._set_state_array(x[0])
            return
        fd = self._forward_dynamics_c
        joint_force = self._joint_force_c
        slope = (None if u_next is None
                 else tuple([(b - a) / period_s for a, b in zip(u, u_next)]))

        def f(ts: float, x: Vec) -> Vec:
            # ẋ = (q̇, q̈(q, q̇, B u(ts) + d(ts))): u held, or ramped along the period.
            us = u
            if slope is not None:
                dt = ts - t
                if len(u) == 2:  # unrolled: the same operations as the loop below
                    us = (u[0] + slope[0] * dt, u[1] + slope[1] * dt)
                else:
                    us = tuple([a + s * dt for a, s in zip(u, slope)])
            q, qd = x[:n], x[n:]
            return qd + fd(q, qd, joint_force(ts, q, us))

        self.xc = rk4_hold(f, t, self.xc, period_s, self.substeps)

    def arrays_of(self, qdd: Vec) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(q, q̇, q̈)`` as arrays, ``q̈`` the tuple acceleration_c just returned: the
        arrays a URDF arm already holds (no conversion), for a caller on arrays."""
        x = self._state_array()
        hit = self._qdd
        a = hit[1] if hit is not None and hit[0] is qdd else np.array(qdd, dtype=float)
        return x[:self.n], x[self.n:], a

    def _state_array(self) -> FloatArray:
        # ``xc`` as an array, converted once per state: a step leaves its result here, and
        # the identity check drops it when anything else set ``xc``. Never written to.
        if self._xa_of is not self.xc:
            self._xa, self._xa_of = np.array(self.xc, dtype=float), self.xc
        return self._xa  # type: ignore[return-value]

    def _own_stack(self) -> Stack:
        if self._stack is None:
            self._stack = Stack((self,))
        return self._stack

    def _first_stage(self, t: float, u: Vec) -> FloatArray | None:
        # q̈ at (xc, t, u) when acceleration_c last evaluated exactly that: a step from
        # there starts with it. Used once: the state moves on.
        k1, self._k1 = self._k1, None
        if k1 is not None and k1[0] is self.xc and k1[1] == t and k1[2] == u:
            return k1[3]
        return None

    def _set_state_array(self, x: FloatArray) -> None:
        self.xc = tuple(x.tolist())
        self._xa, self._xa_of = x, self.xc  # the next step's x0, without a conversion

    # -- array form, generated from the component forms above --------------------------
    input_torque = array_form(input_torque_c)
    acceleration = array_form(acceleration_c)
    step = array_form(step_c, returns='none')


def can_step_pair(first: SimulatedArm, second: SimulatedArm) -> bool:
    """True when :func:`step_pair_c` applies: two URDF arms stepping on arrays (one arm
    each, float components) with the same substeps."""
    return (first._arrays and second._arrays and first.substeps == second.substeps
            and type(first.xc[0]) is float and type(second.xc[0]) is float)


def step_pair_c(first: SimulatedArm, second: SimulatedArm, t: float, u_first: Vec,
                u_first_next: Vec | None, u_second: Vec, period_s: float) -> None:
    """``first.step_c(t, u_first, period_s, u_first_next)`` and ``second.step_c(t,
    u_second, period_s)`` as one RK4 over the stacked state ``[x_first, x_second]``: the
    arms do not interact within a period, so each component gets the very operations of its
    own step (the same bits), and the stage arithmetic (and its numpy calls) runs once for
    both. Only where :func:`can_step_pair` (the offline loop's master and slave)."""
    pair = first._pair
    if pair is None or pair[0] is not second:
        pair = first._pair = (second, Stack((first, second)))
    x1, x2 = pair[1].step((first._state_array(), second._state_array()), t, period_s,
                          first.substeps, ((u_first, u_first_next), (u_second, None)),
                          (first._first_stage(t, u_first), second._first_stage(t, u_second)))
    first._set_state_array(x1)
    second._set_state_array(x2)
