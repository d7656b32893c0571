"""A bounded-speed move to a home pose: the reference the master holds while ``--home`` brings
the slave there before tele-operation starts.

Per joint, the cosine (half-period) profile from ``q_a`` to ``q_b`` over ``T``::

    q(s)  = q_a + (q_b - q_a) (1 - cos(pi s)) / 2,      s = t / T in [0, 1]
    q̇(s)  = (q_b - q_a) pi / (2 T) sin(pi s)
    q̈(s)  = (q_b - q_a) pi² / (2 T²) cos(pi s)

The peak speed is ``|q_b - q_a| pi / (2 T)``; ``T`` is the shortest time that keeps every
joint within ``max_speed_rad_s`` (all joints arrive together). It starts and ends at rest.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import CoreError
from .validation import FloatArray


class HomingMove:
    """The move from ``q_start`` to ``q_goal`` (rad, shape ``(n,)``) at most
    ``max_speed_rad_s`` per joint.

    :raises CoreError: for non-finite poses, mismatched shapes or a speed that is not > 0.
    """

    def __init__(self, q_start: object, q_goal: object, max_speed_rad_s: float) -> None:
        a = np.asarray(q_start, dtype=float).reshape(-1)
        b = np.asarray(q_goal, dtype=float).reshape(-1)
        if a.shape != b.shape or not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise CoreError(f'homing: expected two finite poses of the same size, got '
                            f'{a.tolist()} and {b.tolist()} rad')
        if not max_speed_rad_s > 0 or not math.isfinite(max_speed_rad_s):
            raise CoreError(f'homing: expected a finite speed > 0 rad/s, got {max_speed_rad_s}')
        self.q_start, self.q_goal = a, b
        self.delta = b - a
        self.duration_s = float(np.max(np.abs(self.delta), initial=0.0)) * math.pi / (
            2.0 * max_speed_rad_s)

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(q, q̇, q̈)`` at ``t_s`` s after the start (held at the goal after the end)."""
        T = self.duration_s
        if T <= 0.0 or t_s >= T:
            return self.q_goal.copy(), np.zeros_like(self.delta), np.zeros_like(self.delta)
        s = max(0.0, t_s) / T
        c, sn = math.cos(math.pi * s), math.sin(math.pi * s)
        return (self.q_start + self.delta * (1.0 - c) / 2.0,
                self.delta * (math.pi / (2.0 * T)) * sn,
                self.delta * (math.pi ** 2 / (2.0 * T * T)) * c)
