"""RK4 of one or two URDF arms on arrays, stacked, with the stage arithmetic in two kernels.

:class:`~.plant.SimulatedArm` steps a URDF arm (``A = I``, one arm, float components) here,
and :func:`~.plant.step_pair_c` steps the offline loop's master and slave together, as one
RK4 over the stacked state ``[q₁, q̇₁, q₂, q̇₂]``. It is :func:`.integrators.rk4_step`'s
classical RK4 (``x + h/6 (((k₁ + 2 k₂) + 2 k₃) + k₄)``, the stages at ``t``, ``t + h/2``,
``t + h/2``, ``t + h``) of the plant's ``ẋ = (q̇, q̈(q, q̇, B(q) u(t) + d(t, q) + τ_x - b ⊙ q̇))``
(:class:`~.plant.SimulatedArm` says what each term is): ``u`` held, or ramped linearly to
``u_next`` as ``u + ((u_next - u) / T) (t - t₀)``; ``B u = Jᵀ F`` for a force at the end
effector (``Σ_r J[r, j] F_r``, rows in order), ``u`` itself for a joint torque.

The Pinocchio calls (``aba``, ``computeFrameJacobian``) are made from Python; everything
between them is one call of :func:`_torques` (every arm's generalised force at a stage) and
one of :func:`_advance` (fold the stage's ``k`` into the RK4 sum, write the next stage's
state) per stage, on preallocated buffers the Pinocchio calls read through views. numpy
would take about 12 calls of its own per stage (each ~1 µs on 6-vectors, most of it fixed
cost). The kernels are compiled by numba (``cache=True``, so a process after the first
loads them from ``__pycache__``); numba does not contract ``a * b + c`` into an FMA without
``fastmath``, so the compiled kernels give the very bits of the same functions run as plain
Python (``test_urdf_stacked``), which is what runs when numba cannot be imported or
``TELEOP_NDOB_JIT=0``. Measured on the ``ur5_payload`` arms (docs/robots.md, Speed): the
master's ``q̈`` and the stacked step of both arms take 29 µs of Python per period beside
their 23 µs of Pinocchio calls, against 46 µs on the numpy stages this replaced (1.6x;
alternated three times, load 2-3); 26-28 against 56-69 µs at load 3-5 (2.1-2.5x).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .jit import Kernels
from .validation import FloatArray

# Flags of one arm (``lay[4 + j]``).
RAMP, DIST, EXTRA, FRICTION, JACOBIAN = 1, 2, 4, 8, 16
# Rows of an arm's parameter block ``P[j]``: input at the period's start and end,
# disturbance at the stage, extra joint torque, friction coefficients, the stage's torque.
U0, U1, D, EX, B, TAU = range(6)
# ``lay``: n₁, n₂, m₁, m₂ (input dimensions), flags₁, flags₂, then each arm's Jacobian rows.
_ROWS = 6


def _arm_torque(Xb: Any, P: Any, lay: Any, j: int, J: Any, dt: float, period: float) -> None:
    # P[j, TAU] = B u(t₀ + dt) + d + τ_x - b ⊙ q̇ of arm j at the stage state Xb[1]: the
    # plant's terms, added in its order, one at a time.
    xs = Xb[1]
    n = lay[j]
    m = lay[2 + j]
    fl = lay[4 + j]
    o = 0 if j == 0 else 2 * lay[0]
    p = P[j]
    for i in range(n):
        if fl & JACOBIAN:
            x = 0.0
            for r in range(m):
                f = p[U0, r]
                if fl & RAMP:
                    f = f + (p[U1, r] - p[U0, r]) / period * dt
                if r == 0:
                    x = J[lay[_ROWS + 6 * j + r], i] * f
                else:
                    x = x + J[lay[_ROWS + 6 * j + r], i] * f
        else:
            x = p[U0, i]
            if fl & RAMP:
                x = x + (p[U1, i] - p[U0, i]) / period * dt
        if fl & DIST:
            x = x + p[D, i]
        if fl & EXTRA:
            x = x + p[EX, i]
        if fl & FRICTION:
            x = x - p[B, i] * xs[o + n + i]
        p[TAU, i] = x


def _torques(Xb: Any, P: Any, lay: Any, J: Any, j: int, dt: float, period: float) -> None:
    # :func:`_arm_torque` of arm j, given its Jacobian J at the stage (a dummy without one).
    _arm_torque(Xb, P, lay, j, J, dt, period)


def _advance(Xb: Any, P: Any, lay: Any, a1: Any, a2: Any, stage: int, h: float,
             dt_next: float, period: float, mask: int) -> None:
    # RK4 bookkeeping on Xb = [x₀, x_stage, Σ]: stage 0-2 folds k = (q̇_stage, q̈) into Σ and
    # writes the next stage's state x₀ + c k; stage 3 writes the step's end into x₀ and
    # x_stage. The stacked arms are elementwise independent: each component gets the
    # operations of its own arm's step. Then the torque of each arm in ``mask`` (bit j: arms
    # without a Jacobian whose disturbance, if any, is already in P[j, D]) at the next stage.
    x0, xs, acc = Xb[0], Xb[1], Xb[2]
    c = 0.5 * h if stage < 2 else h
    h6 = h / 6.0
    for j in range(2):
        n = lay[j]
        o = 0 if j == 0 else 2 * lay[0]
        a = a1 if j == 0 else a2
        for i in range(n):
            iq = o + i
            iv = iq + n
            kq = xs[iv]
            kv = a[i]
            if stage == 0:
                sq, sv = kq, kv
            elif stage == 3:
                sq, sv = acc[iq] + kq, acc[iv] + kv
            else:
                sq, sv = acc[iq] + 2.0 * kq, acc[iv] + 2.0 * kv
            acc[iq] = sq
            acc[iv] = sv
            if stage == 3:
                xq = x0[iq] + h6 * sq
                xv = x0[iv] + h6 * sv
                x0[iq] = xq
                xs[iq] = xq
                x0[iv] = xv
                xs[iv] = xv
            else:
                xs[iq] = x0[iq] + c * kq
                xs[iv] = x0[iv] + c * kv
    for j in range(2):
        if (mask >> j) & 1:
            _arm_torque(Xb, P, lay, j, Xb, dt_next, period)  # Xb: no Jacobian is read


#: The kernels, compiled by numba on first use (core/jit.py); ``KERNELS.plain`` are the same
#: as plain Python (same operations, same bits): the reference, and the fallback.
KERNELS = Kernels((_torques, _advance), helpers=(_arm_torque,))


def kernels() -> tuple[Callable[..., None], ...]:
    """``(_torques, _advance)`` compiled by numba (on first use; cached on disk), or the
    plain Python ones without numba or with ``TELEOP_NDOB_JIT=0``."""
    return KERNELS.get()


class _Lane:
    """One arm's constant part of a stacked step: its Pinocchio model and data, the
    Jacobian rows of its input (None: a joint torque), friction, disturbance."""

    def __init__(self, arm: Any) -> None:
        import pinocchio as pin

        model = arm.model
        self.arm = arm
        self.n = model.n
        self.m, self.d, self.ee = model.model, model.data, model._ee
        self.aba, self.jac, self.lwa = pin.aba, pin.computeFrameJacobian, pin.LOCAL_WORLD_ALIGNED
        self.rows: tuple[int, ...] | None = None
        if arm._tip_force and model.task_axes != 'joint':
            self.rows = tuple(np.arange(6)[model._rows if model._jrows is None
                                           else slice(0, 6)].tolist())
        self.b = model._b_pin if model._has_friction else None
        self.dist = arm._disturbance_c
        self.dist_q = self.dist is not None and arm._disturbance_needs_q
        self.d_ts: float | None = None  # the time of the disturbance in the buffer
        # ``profile.value_into(t, buffer)`` of a time profile that has it, else None
        self.fill: Callable[[float, FloatArray], None] | None = None
        self.into = (getattr(arm.disturbance, 'value_into', None)
                     if self.dist is not None and not self.dist_q else None)
        # set by Stack: the offset in the stacked state, views of the buffers, the flags
        self.o = 0
        self.q = self.v = self.tau = self.dbuf = self.u0 = self.u1 = self.ex = np.zeros(0)
        self.flags = 0


    def put_d(self, ts: float) -> None:
        """The time profile's ``d(ts)`` into the arm's buffer."""
        if self.fill is not None:
            self.fill(ts, self.dbuf)
        else:
            self.dbuf[:] = self.dist(ts, ())  # type: ignore[misc]
        self.d_ts = ts


class Stack:
    """Buffers and views for stepping ``arms`` (one or two :class:`~.plant.SimulatedArm` of
    URDF arms) together; :meth:`step` and :meth:`acceleration` are their RK4 and their
    ``q̈`` at the current state."""

    def __init__(self, arms: Sequence[Any]) -> None:
        self.lanes = [_Lane(a) for a in arms]
        ns = [ln.n for ln in self.lanes] + [0]
        S = 2 * (ns[0] + ns[1])
        w = max([6] + ns)
        self.Xb = np.zeros((3, S))  # x₀, the stage's state, the RK4 sum
        self.P = np.zeros((2, 6, w))  # per arm: U0, U1, D, EX, B, TAU
        self.lay = np.zeros(_ROWS + 12, dtype=np.int64)
        self.lay[0], self.lay[1] = ns[0], ns[1]
        self.a_dummy = np.zeros(1)
        #: arms whose stage torque _advance computes (no Jacobian, d not depending on q)
        self.fused = 0
        o = 0
        for j, ln in enumerate(self.lanes):
            n = ln.n
            ln.o = o
            ln.q, ln.v = self.Xb[1, o:o + n], self.Xb[1, o + n:o + 2 * n]
            ln.tau = self.P[j, TAU, :n]
            ln.dbuf = self.P[j, D, :n]
            if ln.into is not None:  # the buffer holds d(t) from a first full write on
                ln.dbuf[:] = ln.dist(0.0, ())  # type: ignore[misc]
                ln.fill = ln.into
            fl = 0
            if ln.rows is not None:
                fl |= JACOBIAN
                m = len(ln.rows)
                self.lay[_ROWS + 6 * j:_ROWS + 6 * j + m] = ln.rows
            else:
                m = n
                if not ln.dist_q:
                    self.fused |= 1 << j
            self.lay[2 + j] = m
            ln.u0, ln.u1, ln.ex = self.P[j, U0, :m], self.P[j, U1, :m], self.P[j, EX, :n]
            if ln.b is not None:
                fl |= FRICTION
                self.P[j, B, :n] = ln.b
            if ln.dist is not None:
                fl |= DIST
            ln.flags = fl
            o += 2 * n
        self.served = [bool((self.fused >> j) & 1) for j in range(len(self.lanes))]
        self.fused_d = [ln for j, ln in enumerate(self.lanes)
                        if self.served[j] and ln.dist is not None]
        self.torques, self.advance = kernels()
        self._last: list[FloatArray] = []  # what the last step returned

    def _load(self, j: int, u: Sequence[float], u_next: Sequence[float] | None) -> None:
        # inputs and the extra joint torque of arm j for the coming stages
        ln = self.lanes[j]
        ln.u0[:] = u
        fl = ln.flags
        if u_next is not None:
            ln.u1[:] = u_next
            fl |= RAMP
        extra = ln.arm.joint_torque_c
        if extra is not None:
            ln.ex[:] = extra
            fl |= EXTRA
        self.lay[4 + j] = fl
        ln.d_ts = None

    def _arm_force(self, j: int, ln: _Lane, ts: float, dt: float, period: float) -> None:
        # P[j, TAU] at the stage state and time ts, for an arm _advance does not serve
        if ln.dist_q:
            ln.dbuf[:] = ln.dist(ts, tuple(ln.q.tolist()))
        elif ln.dist is not None and ln.d_ts != ts:
            ln.put_d(ts)
        J = self.Xb if ln.rows is None else ln.jac(ln.m, ln.d, ln.q, ln.ee, ln.lwa)
        self.torques(self.Xb, self.P, self.lay, J, j, dt, period)

    def acceleration(self, x: FloatArray, t: float, u: Sequence[float]) -> FloatArray:
        """``q̈`` of the one arm at state ``x`` and time ``t`` under input ``u`` held: the
        first stage of :meth:`step` from there."""
        ln = self.lanes[0]
        self.Xb[1, :2 * ln.n] = x
        self._load(0, u, None)
        self._arm_force(0, ln, t, 0.0, 1.0)
        return ln.aba(ln.m, ln.d, ln.q, ln.v, ln.tau)  # type: ignore[no-any-return]

    def step(self, x0s: Sequence[FloatArray], t: float, period_s: float, substeps: int,
             inputs: Sequence[tuple[Sequence[float], Sequence[float] | None]],
             first: Sequence[FloatArray | None]) -> list[FloatArray]:
        """RK4 of every arm from ``x0s`` over ``[t, t + period_s]`` in ``substeps`` steps;
        ``inputs``: each arm's ``(u, u_next or None)``; ``first``: each arm's q̈ at its
        first stage when already known (:meth:`acceleration`), else None. Returns each
        arm's end state (views of one new array, never written)."""
        Xb, P, lay = self.Xb, self.P, self.lay
        lanes = self.lanes
        last = self._last
        # Xb[0] and Xb[1] hold the last step's end: only a state set since is copied in
        if any(x is not y for x, y in zip(x0s, last)) or len(last) != len(x0s):
            for j, x in enumerate(x0s):
                Xb[0, lanes[j].o:lanes[j].o + len(x)] = x
            Xb[1] = Xb[0]
        for j in range(len(x0s)):
            self._load(j, *inputs[j])
        h = period_s / substeps
        times = [t, t + 0.5 * h, t + 0.5 * h, t + h]
        for i in range(1, substeps):
            ti = t + i * h
            times += (ti, ti + 0.5 * h, ti + 0.5 * h, ti + h)
        end = len(times) - 1
        fused, served, fused_d = self.fused, self.served, self.fused_d
        a = [self.a_dummy, self.a_dummy]
        for j, ln in enumerate(lanes):  # the first stage's torques _advance will not give
            if served[j] and first[j] is None:
                self._arm_force(j, ln, t, 0.0, period_s)
        advance, aba = self.advance, lanes[0].aba
        arms = list(enumerate(lanes))
        for k, ts in enumerate(times):
            for j, ln in arms:
                if k == 0 and first[j] is not None:
                    a[j] = first[j]  # type: ignore[assignment]
                    continue
                if not served[j]:
                    self._arm_force(j, ln, ts, ts - t, period_s)
                a[j] = aba(ln.m, ln.d, ln.q, ln.v, ln.tau)
            if k < end:
                tn = times[k + 1]
                for ln in fused_d:  # d at the next stage's time, for _advance
                    if ln.d_ts != tn:
                        ln.put_d(tn)
                advance(Xb, P, lay, a[0], a[1], k & 3, h, tn - t, period_s, fused)
            else:
                advance(Xb, P, lay, a[0], a[1], k & 3, h, 0.0, period_s, 0)
        out = Xb[0].copy()
        self._last = [out[ln.o:ln.o + 2 * ln.n] for ln in lanes]
        return self._last
