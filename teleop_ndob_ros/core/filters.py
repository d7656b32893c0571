"""The filtered derivative the ``ttc`` node uses when ``master_acceleration_source`` is
``differentiate``: an estimate of ``q̈_m`` from sampled master velocities ``q̇_m``.

A real master (docs/equations.md, "where q̈_m comes from")
measures positions and velocities but not
accelerations, so the controller (20) needs ``q̈_m`` estimated. The estimator is the backward
difference of the velocity, smoothed by a first-order low-pass with cut-off ``f_c`` whose pole
is matched exactly (``a = e^{-h/τ}``, ``τ = 1 / (2π f_c)``)::

    y_k = a_k y_{k-1} + (1 - a_k) (v_k - v_{k-1}) / h_k,    a_k = exp(-h_k / τ)

``h_k`` is the time between samples, so irregular sampling (a skipped realtime tick) is
handled: ``a_k`` is recomputed whenever ``h_k`` changes. The filter is stable for every
``h > 0`` (``0 < a < 1``), passes a constant acceleration exactly in steady state (for a ramp
``v = c t`` the difference is ``c`` and ``y → c``), and lags a sinusoid of frequency ``f`` by
about ``atan(f / f_c)``. The first sample gives ``y = 0``: no derivative exists yet.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import CoreError, NotFiniteError, ShapeError
from .validation import FloatArray


class FilteredDerivative:
    """Low-pass filtered backward difference of an ``(n,)`` signal (see module docstring).

    :param n: signal size.
    :param cutoff_hz: low-pass cut-off ``f_c`` (Hz), > 0.
    """

    def __init__(self, n: int, cutoff_hz: float) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise CoreError(f'cutoff_hz: expected a finite value > 0, got {cutoff_hz!r}')
        self.n = int(n)
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
        self._h_s: float | None = None
        self._a = 0.0
        self._v_prev: FloatArray | None = None
        self.y = np.zeros(self.n)

    def reset(self, v: FloatArray | None = None) -> FloatArray:
        """Forget the history; ``v`` (if given) becomes the previous sample. Returns ``y = 0``."""
        self.y = np.zeros(self.n)
        self._v_prev = None if v is None else self._check(v).copy()
        return self.y

    def _check(self, v: object) -> FloatArray:
        a = np.asarray(v, dtype=float)
        if a.shape != (self.n,):
            raise ShapeError(f'v: expected shape ({self.n},), got {a.shape}')
        if not np.all(np.isfinite(a)):
            raise NotFiniteError(f'v: expected finite values, got {a.tolist()}')
        return a

    def update(self, v: object, h_s: float) -> FloatArray:
        """Feed the sample ``v`` taken ``h_s`` seconds after the previous one; return ``y``
        (unit of ``v`` per second)."""
        va = self._check(v)
        if self._v_prev is None:
            self._v_prev = va.copy()
            return self.y
        if not (math.isfinite(h_s) and h_s > 0.0):
            raise CoreError(f'h_s: expected a finite period > 0, got {h_s!r}')
        if h_s != self._h_s:
            self._a = math.exp(-h_s / self.tau_s)
            self._h_s = h_s
        a = self._a
        self.y = a * self.y + (1.0 - a) * (va - self._v_prev) / h_s
        self._v_prev = va.copy()
        return self.y
