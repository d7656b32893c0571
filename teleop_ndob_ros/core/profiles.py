"""Time profiles for the human force ``F_H(t)`` (N) and the disturbance ``d(t)`` (N m).

Each profile is a pure function of time with its exact time derivative: ``value(t)`` and
``derivative(t)``, both of shape ``(m,)`` (or ``coeff_shape`` when coefficients carry a batch
axis). The derivative feeds the ISS bounds (19) and (36), which need ``sup |ḋ|``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from .errors import CoreError
from .linalg import Vec, fn, split
from .validation import FloatArray


@runtime_checkable
class Profile(Protocol):
    """A signal of time with its derivative."""

    def value(self, t: float) -> FloatArray:
        """The signal at time ``t`` (s)."""
        ...

    def derivative(self, t: float) -> FloatArray:
        """Its time derivative at ``t`` (unit/s)."""
        ...


def _arr(x: object) -> FloatArray:
    return np.asarray(x, dtype=float)


def value_form(profile: Profile) -> Callable[[float], Vec]:
    """``t -> value(t)`` in component form (see :mod:`.linalg`): the profile's own
    ``value_c`` when its ``value`` is the one built on it, else an adapter around ``value``."""
    value_c = getattr(profile, 'value_c', None)
    cls = type(profile)
    owner_v = next((k for k in cls.__mro__ if 'value' in vars(k)), None)
    owner_c = next((k for k in cls.__mro__ if 'value_c' in vars(k)), None)
    if value_c is not None and owner_c is not None and owner_v is not None and issubclass(
            owner_c, owner_v):
        return value_c  # type: ignore[no-any-return]

    def adapter(t: float) -> Vec:
        return split(np.asarray(profile.value(t), dtype=float))

    return adapter


class PaperHumanForce:
    """Eq. (45): ``F_H = [0.2 cos(0.5 t), 2 sin(0.5 t)]`` N."""

    def value_c(self, t: float) -> Vec:
        return (0.2 * math.cos(0.5 * t), 2.0 * math.sin(0.5 * t))

    def value(self, t: float) -> FloatArray:
        return np.array(self.value_c(t))

    def derivative(self, t: float) -> FloatArray:
        return np.array([-0.1 * math.sin(0.5 * t), math.cos(0.5 * t)])


class PaperDisturbance:
    """Eq. (47): ``d = [10 + 20 sin(0.1 t), 50 + 20 sin(2 t)]`` N m."""

    def value_c(self, t: float) -> Vec:
        return (10.0 + 20.0 * math.sin(0.1 * t), 50.0 + 20.0 * math.sin(2.0 * t))

    def value(self, t: float) -> FloatArray:
        return np.array(self.value_c(t))

    def derivative(self, t: float) -> FloatArray:
        return np.array([2.0 * math.cos(0.1 * t), 40.0 * math.cos(2.0 * t)])

    def derivative_many(self, ts: FloatArray) -> FloatArray:
        """:meth:`derivative` at each of the times ``ts`` (N,), as rows (N, 2)."""
        return np.column_stack([2.0 * np.cos(0.1 * ts), 40.0 * np.cos(2.0 * ts)])


class Constant:
    """``value(t) = offset``."""

    def __init__(self, offset: FloatArray) -> None:
        self.offset = _arr(offset)
        self._offset_c = split(self.offset)

    def value_c(self, t: float) -> Vec:
        return self._offset_c

    def value(self, t: float) -> FloatArray:
        return self.offset.copy()

    def derivative(self, t: float) -> FloatArray:
        return np.zeros_like(self.offset)


class Step:
    """``offset`` until ``t_step_s``, then ``final``; a linear ramp over ``rise_time_s``.

    With ``rise_time_s = 0`` the step is ideal and its derivative is an impulse, so
    ``sup |ḋ|`` and the ISS bounds are infinite; :meth:`derivative` returns 0 away from it.
    """

    def __init__(self, offset: FloatArray, final: FloatArray, t_step_s: float,
                 rise_time_s: float = 0.0) -> None:
        if rise_time_s < 0.0:
            raise CoreError(f'rise_time_s: expected >= 0, got {rise_time_s}')
        self.offset = _arr(offset)
        self.final = _arr(final)
        self.t_step_s = float(t_step_s)
        self.rise_time_s = float(rise_time_s)
        self._coeff_c = tuple(zip(*(split(c) for c in np.broadcast_arrays(self.offset,
                                                                          self.final))))

    def _fraction(self, t: float) -> float:
        if t < self.t_step_s:
            return 0.0
        if self.rise_time_s == 0.0 or t >= self.t_step_s + self.rise_time_s:
            return 1.0
        return (t - self.t_step_s) / self.rise_time_s

    def value_c(self, t: float) -> Vec:
        frac = self._fraction(t)
        return tuple([o + (f - o) * frac for o, f in self._coeff_c])

    def value(self, t: float) -> FloatArray:
        return self.offset + (self.final - self.offset) * self._fraction(t)

    def derivative(self, t: float) -> FloatArray:
        ramping = self.rise_time_s > 0.0 and self.t_step_s <= t < self.t_step_s + self.rise_time_s
        if ramping:
            return (self.final - self.offset) / self.rise_time_s
        return np.zeros_like(self.offset)

    @property
    def impulsive(self) -> bool:
        """True for an ideal step with a nonzero jump (``sup |ḋ| = ∞``)."""
        return self.rise_time_s == 0.0 and bool(np.any(self.final != self.offset))


class Sinusoid:
    """``offset + amplitude sin(omega t + phase)``, per component; omega in rad/s."""

    def __init__(self, offset: FloatArray, amplitude: FloatArray, omega_rad_s: FloatArray,
                 phase_rad: FloatArray) -> None:
        self.offset = _arr(offset)
        self.amplitude = _arr(amplitude)
        self.omega = _arr(omega_rad_s)
        self.phase = _arr(phase_rad)
        self._coeff_c = tuple(zip(*(split(c) for c in np.broadcast_arrays(
            self.offset, self.amplitude, self.omega, self.phase))))
        # One arm (float coefficients): math.sin directly, the same call fn() would pick.
        self._floats = all(isinstance(x, float) for c in self._coeff_c for x in c)
        # Components with amplitude 0 are their offset (o + 0 sin(.) == o, bit for bit): an
        # n-joint disturbance on two joints of six evaluates two sines.
        self._base = [c[0] for c in self._coeff_c]
        self._active = ([(i, *c) for i, c in enumerate(self._coeff_c) if c[1] != 0.0]
                        if self._floats else [])

    def _fill(self, t: float, out: list[float] | FloatArray) -> None:
        # the components with an amplitude, float coefficients: o + a sin(ω t + φ)
        sin = math.sin
        for i, o, a, w, ph in self._active:
            out[i] = o + a * sin(w * t + ph)

    def value_c(self, t: float) -> Vec:
        if self._floats:
            out = self._base.copy()
            self._fill(t, out)
            return tuple(out)
        out = []
        for o, a, w, ph in self._coeff_c:
            arg = w * t + ph
            out.append(o + a * fn(arg).sin(arg))
        return tuple(out)

    def value_into(self, t: float, out: FloatArray) -> None:
        """:meth:`value_c` written into ``out`` ``(m,)``, the same arithmetic, for a caller
        that keeps the signal in a buffer (core/stacked_rk4.py): with float coefficients
        only the components with an amplitude are written (``out`` holds the others from
        an earlier call), which is what makes it cheaper than ``out[:] = value_c(t)``
        (``ur5_payload``'s disturbance, 2 of 6 joints: 0.44-0.49 µs against 1.05-1.35 µs,
        2.3-2.8x, measured three times)."""
        if self._floats:
            self._fill(t, out)
        else:
            out[:] = self.value_c(t)

    def value(self, t: float) -> FloatArray:
        return self.offset + self.amplitude * np.sin(self.omega * t + self.phase)

    def derivative(self, t: float) -> FloatArray:
        return self.amplitude * self.omega * np.cos(self.omega * t + self.phase)

    def derivative_many(self, ts: FloatArray) -> FloatArray:
        """:meth:`derivative` at each of the times ``ts`` (N,), as rows (N, *shape)."""
        t = np.asarray(ts, dtype=float).reshape((-1,) + (1,) * self.omega.ndim)
        return self.amplitude * self.omega * np.cos(self.omega * t + self.phase)


class Chirp:
    """``offset + amplitude sin(φ(t))``: frequency sweeps linearly from ``f0_hz`` to ``f1_hz``
    over ``duration_s``, then stays at ``f1_hz`` with a continuous phase."""

    def __init__(self, offset: FloatArray, amplitude: FloatArray, f0_hz: float, f1_hz: float,
                 duration_s: float) -> None:
        if duration_s <= 0.0:
            raise CoreError(f'chirp duration_s: expected > 0, got {duration_s}')
        self.offset = _arr(offset)
        self.amplitude = _arr(amplitude)
        self.f0 = float(f0_hz)
        self.f1 = float(f1_hz)
        self.T = float(duration_s)

    def _phase_and_rate(self, t: float) -> tuple[float, float]:
        k = (self.f1 - self.f0) / self.T
        if t <= self.T:
            return 2 * math.pi * (self.f0 * t + 0.5 * k * t * t), 2 * math.pi * (self.f0 + k * t)
        phase_T = 2 * math.pi * (self.f0 * self.T + 0.5 * k * self.T * self.T)
        return phase_T + 2 * math.pi * self.f1 * (t - self.T), 2 * math.pi * self.f1

    def value_c(self, t: float) -> Vec:
        phi, _ = self._phase_and_rate(t)
        s = math.sin(phi)
        return tuple([o + a * s for o, a in zip(
            *(split(c) for c in np.broadcast_arrays(self.offset, self.amplitude)))])

    def value(self, t: float) -> FloatArray:
        phi, _ = self._phase_and_rate(t)
        return self.offset + self.amplitude * math.sin(phi)

    def derivative(self, t: float) -> FloatArray:
        phi, rate = self._phase_and_rate(t)
        return self.amplitude * rate * math.cos(phi)


class BandLimitedNoise:
    """Seeded band-limited noise: ``offset + Σ_k a_k sin(ω_k t + φ_k)`` per component.

    ``components`` frequencies are drawn uniformly in ``(0, cutoff_hz]`` and phases in
    ``[0, 2π)`` from ``numpy.random.default_rng(seed)``; each amplitude is
    ``sigma sqrt(2 / components)`` so the RMS is ``sigma``. Being a finite sum of sinusoids it
    is a smooth, reproducible function of time with an exact derivative.
    """

    def __init__(self, offset: FloatArray, sigma: FloatArray, cutoff_hz: float,
                 components: int = 32, seed: int = 0) -> None:
        if cutoff_hz <= 0.0:
            raise CoreError(f'noise cutoff_hz: expected > 0, got {cutoff_hz}')
        if components < 1:
            raise CoreError(f'noise components: expected >= 1, got {components}')
        self.offset = _arr(offset)
        sigma_a = _arr(sigma) * np.ones_like(self.offset)
        rng = np.random.default_rng(seed)
        m = self.offset.shape[-1]
        self._omega = 2 * math.pi * rng.uniform(0.0, cutoff_hz, size=(m, components))
        self._omega = np.where(self._omega == 0.0, 2 * math.pi * cutoff_hz, self._omega)
        self._phase = rng.uniform(0.0, 2 * math.pi, size=(m, components))
        self._amp = sigma_a[..., None] * math.sqrt(2.0 / components)

    def value(self, t: float) -> FloatArray:
        return self.offset + np.sum(self._amp * np.sin(self._omega * t + self._phase), axis=-1)

    def derivative(self, t: float) -> FloatArray:
        return np.sum(self._amp * self._omega * np.cos(self._omega * t + self._phase), axis=-1)


def sup_norm(profile: Profile, t0_s: float, t1_s: float, *, dt_s: float = 1e-3,
             derivative: bool = True) -> float:
    """``sup_{t0 ≤ t ≤ t1} |p(t)|`` (Euclidean norm) of a profile or its derivative.

    Sampled every ``dt_s``; returns ``inf`` for an ideal step with a jump.
    """
    if derivative and isinstance(profile, Step) and profile.impulsive:
        return math.inf
    ts = np.arange(t0_s, t1_s + dt_s / 2, dt_s)
    many = getattr(profile, 'derivative_many', None) if derivative else None
    if many is not None:  # every sample at once (a 60 s run: 60,001 calls saved)
        rows = np.asarray(many(ts)).reshape(len(ts), -1)
        return float(np.sqrt(np.max(np.einsum('ij,ij->i', rows, rows))))
    f = profile.derivative if derivative else profile.value
    return float(max(math.sqrt(float(np.vdot(v, v))) for v in map(f, ts.tolist())))


class WrenchDisturbance:
    """A disturbance that depends on the arm's configuration: a joint-space profile ``d(t)``
    plus a wrench ``w(t) = [F; τ]`` (N, N m) at an end-effector frame, mapped through that
    frame's 6 x n Jacobian (a contact, a tool load, a wall push)::

        d(t, q) = d_joint(t) + J(q)ᵀ w(t)

    The plant evaluates it at each RK4 stage's own state (:meth:`value_at_c`); ``value(t)``
    has no state and is refused. :attr:`joint` and :attr:`wrench` are the two profiles.

    :param jacobian_c: ``q -> J(q)`` (6 x n, LOCAL_WORLD_ALIGNED) in component form, e.g.
        :meth:`~teleop_ndob_ros.core.urdf.UrdfArm.wrench_jacobian_c`.
    """

    def __init__(self, joint: Profile, wrench: Profile,
                 jacobian_c: Callable[[Vec], tuple[Vec, ...]]) -> None:
        self.joint = joint
        self.wrench = wrench
        self._joint_c = value_form(joint)
        self._wrench_c = value_form(wrench)
        self._jacobian_c = jacobian_c
        w0 = np.asarray(wrench.value(0.0), dtype=float)
        if w0.shape[-1:] != (6,):
            raise CoreError(f'end-effector wrench: expected 6 components [Fx, Fy, Fz, Tx, '
                            f'Ty, Tz], got {w0.shape[-1] if w0.ndim else 0}')

    def value_at_c(self, t: float, q: Vec) -> Vec:
        """``d(t, q)`` in component form."""
        J = self._jacobian_c(q)
        w = self._wrench_c(t)
        d = self._joint_c(t)
        return tuple([d[j] + sum(J[i][j] * w[i] for i in range(6)) for j in range(len(d))])

    def value_at(self, t: float, q: FloatArray) -> FloatArray:
        """``d(t, q)``, N m."""
        return np.array(self.value_at_c(t, split(np.asarray(q, dtype=float))))

    def value(self, t: float) -> FloatArray:
        raise CoreError('an end-effector wrench disturbance depends on the configuration: '
                        'expected value_at(t, q)')

    def derivative(self, t: float) -> FloatArray:
        raise CoreError('an end-effector wrench disturbance depends on the configuration: '
                        'its rate has no time-only form')


def disturbance_at_c(profile: Profile) -> Callable[[float, Vec], Vec]:
    """``(t, q) -> d`` in component form for any disturbance: a :class:`WrenchDisturbance`'s
    own, else the time profile (``q`` unused)."""
    at = getattr(profile, 'value_at_c', None)
    if at is not None:
        return at  # type: ignore[no-any-return]
    value_c = value_form(profile)
    return lambda t, q: value_c(t)


def disturbance_at(profile: Profile, t: float, q: FloatArray) -> FloatArray:
    """``d(t, q)`` of any disturbance as an array (see :func:`disturbance_at_c`)."""
    at = getattr(profile, 'value_at', None)
    return at(t, q) if at is not None else profile.value(t)  # type: ignore[no-any-return]
