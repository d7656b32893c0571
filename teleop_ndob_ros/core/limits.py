"""Joint position and velocity limits as a safety check on the slave's state.

A real arm's driver faults when a joint leaves its position range or exceeds its velocity
limit (the URDF's ``<limit lower upper velocity>``); the rig stops there too, with one
message naming the joint, the value and the limit. The TTC node checks every slave sample
(simulated or from a real driver), the offline loop every simulated one, so a lockstep run
and ``simulate`` stop at the same sample. Values at or beyond :data:`NO_LIMIT` mean "no
limit" (the analytic arm, a continuous joint).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from operator import le

from .errors import DivergenceError
from .linalg import Vec

#: A limit at or beyond this magnitude is no limit (rad, rad/s).
NO_LIMIT = 1e6


class JointLimitError(DivergenceError):
    """A joint of the slave left its position range or exceeded its velocity limit."""


@dataclass(frozen=True)
class JointLimits:
    """Per-joint ``lower <= q <= upper`` and ``|q̇| <= velocity`` (rad, rad/s), joints
    named in ``names`` (the order of ``q``)."""

    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]

    @staticmethod
    def of(names: Sequence[str], lower: Sequence[float], upper: Sequence[float],
           velocity: Sequence[float]) -> JointLimits | None:
        """The limits, or None when no joint has one (nothing to check)."""
        lim = JointLimits(tuple(names), tuple(map(float, lower)), tuple(map(float, upper)),
                          tuple(map(float, velocity)))
        if all(lo <= -NO_LIMIT for lo in lim.lower) and all(
                hi >= NO_LIMIT for hi in lim.upper + lim.velocity):
            return None
        return lim

    def check_c(self, t: float, x: Vec) -> None:
        """Raise :class:`JointLimitError` for the first joint outside its limits; ``x`` is
        the state ``[q, q̇]`` in component form (floats, or arrays for a batch: any member)."""
        n = len(self.names)
        if type(x[0]) is float:  # one arm within its limits: C-level passes, no Python loop
            try:  # map stops at the n limits: the first n of x are q; NaN fails every test
                if all(map(le, self.lower, x)) and all(map(le, x, self.upper)) \
                        and all(map(le, map(abs, x[n:]), self.velocity)):
                    return
            except ValueError:  # array components among the floats (a batch)
                pass
        for j in range(n):
            q, qd = x[j], x[n + j]
            lo, hi, v = self.lower[j], self.upper[j], self.velocity[j]
            if type(q) is float:
                bad_q = not lo <= q <= hi
                bad_v = not abs(qd) <= v  # type: ignore[arg-type]
            else:
                import numpy as np

                bad_q = bool(np.any(~((lo <= q) & (q <= hi))))
                bad_v = bool(np.any(~(np.abs(qd) <= v)))
            if bad_q:
                raise JointLimitError(
                    f'joint {self.names[j]!r} at q = {_show(q)} rad, t = {t:.6f} s: outside '
                    f'its position limits [{lo:g}, {hi:g}] rad (the URDF, or the tighter '
                    'ttc.position_lower_rad/upper_rad)')
            if bad_v:
                raise JointLimitError(
                    f'joint {self.names[j]!r} at qdot = {_show(qd)} rad/s, t = {t:.6f} s: '
                    f'beyond its velocity limit {v:g} rad/s (the URDF, or the tighter '
                    'ttc.velocity_limit_rad_s)')


def _show(v: object) -> str:
    if isinstance(v, float):
        return f'{v:.6g}' if math.isfinite(v) else str(v)
    return str(v)
