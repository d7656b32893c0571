"""The operator's arm holding the master's handle: an impedance about an intended motion.

The operator is modelled as a stiffness and a damping at the hand pulling the handle toward
where the operator means it to be, plus a feed-forward force (Hogan 1985, "Impedance
control", J. Dyn. Sys. Meas. Control 107(1); the same second-order hand model Tsuji et al.
identified, "Human hand impedance characteristics during maintained posture", Biol. Cybern.
72:475-485, 1995)::

    F_h = F_ff(t) + K_h (x_d(t) - x(q_m)) + B_h (ẋ_d(t) - J(q_m) q̇_m)        (human impedance)
    τ_h = J(q_m)ᵀ F_h                                                       (Sec. VI, τ = Jᵀ F)

``x_d`` is the intended path. By default it is the path the master follows today, open loop,
under the paper's (45) force (:func:`reference_path`), and ``F_ff`` is (45) itself: with no
force feedback the impedance term is exactly zero at every sample and the loop is today's,
bit for bit. Feedback then pushes the master off that path and the operator's impedance
resists: what the hand feels is the reaction ``τ_felt = -Jᵀ (F_h - F_ff)``. For URDF arms
the intended path may instead be given in task space (:class:`CirclePath`: a circle from the
hand's start, through the master's own forward kinematics); the impedance then pulls the
hand onto it, and the loop is no longer today's at ``K_f = 0``.

Values (:class:`HumanArmParams`): hand stiffness in posture maintenance is a few hundred N/m
and hand viscosity of the order of 10 N s/m in the horizontal plane (Tsuji et al. 1995;
Gomi & Osu 1998, "Task-dependent viscoelasticity of human multijoint arm", J. Neurosci.
18(21):8965-8978, who also show both rise roughly in proportion to the force held). The
defaults, 300 N/m and 10 N s/m, are a relaxed grip in that range, isotropic (the measured
ellipses are not: an anisotropic ``K_h`` is a 2 x 2 matrix away).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import OutOfRangeError
from .grid import SampleGrid
from .linalg import Vec, join, split
from .plant import SimulatedArm
from .profiles import Profile, value_form
from .robot import RobotModel, component_form
from .validation import FloatArray


@dataclass(frozen=True)
class HumanArmParams:
    """The operator's hand impedance (module docstring), SI units, task space."""

    stiffness_N_per_m: float = field(default=300.0, metadata={
        'description': 'hand stiffness K_h toward the intended path (Tsuji et al. 1995)',
        'range': (0.0, 5000.0)})
    damping_Ns_per_m: float = field(default=10.0, metadata={
        'description': 'hand damping B_h (Tsuji et al. 1995; Gomi & Osu 1998)',
        'range': (0.0, 200.0)})


@dataclass(frozen=True)
class ReferencePath:
    """The intended joint path ``(q_d, q̇_d)`` at every sample, ``(steps + 1, n)`` each."""

    q: FloatArray
    qd: FloatArray


def reference_path(master: RobotModel, q0: FloatArray, qd0: FloatArray, force: Profile,
                   grid: SampleGrid, *, substeps: int = 1) -> ReferencePath:
    """The path the master follows under ``force`` alone, open loop, sampled on ``grid``:
    the same integrator and the same first-order hold as the loop
    (:func:`~.simulation.run_loop`), so a master that feels nothing else stays on it bit for
    bit."""
    arm = SimulatedArm(master, q0, qd0, substeps=substeps, input_kind='tip_force')
    f = value_form(force)
    times = grid.times().tolist()
    n = master.n
    rows = np.empty((grid.steps + 1, 2 * n))
    F = f(0.0)
    rows[0] = arm.xc
    for k in range(1, grid.steps + 1):
        F_prev, F = F, f(times[k])
        arm.step_c(times[k - 1], F_prev, grid.h_s, F)
        rows[k] = arm.xc
    return ReferencePath(q=rows[:, :n], qd=rows[:, n:])


@dataclass(frozen=True)
class TaskPath:
    """The intended hand path in task space at every sample: ``x`` (m) and ``ẋ`` (m/s),
    ``(steps + 1, m)`` each, ``m`` the master's task dimension."""

    x: FloatArray
    xd: FloatArray


#: the operator's intended motion: the master's own path under the force (:func:`reference_path`)
#: or a hand circle (:class:`CirclePath`)
INTENDED_PATHS = ('model', 'circle')


@dataclass(frozen=True)
class CirclePath:
    """An intended circle of the hand (a task-space path for URDF arms, issue item 1): it
    starts at the hand's start ``x_0 = FK(q_0)`` (the master's own forward kinematics:
    Pinocchio for a :class:`~.urdf.UrdfArm`), centre ``x_0 - r e_a``, in the plane of task
    axes ``(a, b)``, one turn per ``period_s``, counter-clockwise from ``+e_b``::

        x_d(t) = x_0 + r ((cos ωt - 1) e_a + sin ωt e_b),   ẋ_d = r ω (-sin ωt e_a + cos ωt e_b)
    """

    radius_m: float = field(default=0.09, metadata={
        'description': 'radius of the intended circle (m)', 'range': (0.0, 2.0)})
    period_s: float = field(default=10.0, metadata={
        'description': 'one turn of the intended circle (s)', 'range': (1e-3, 1e6)})
    axes: tuple[int, int] = (0, 1)

    def build(self, master: RobotModel, q0: FloatArray, grid: SampleGrid) -> TaskPath:
        """The path on ``grid`` for a master starting at ``q0``."""
        x0 = np.asarray(master.forward_kinematics(np.asarray(q0, dtype=float)), dtype=float)
        a, b = self.axes
        if not (0 <= a < x0.size and 0 <= b < x0.size and a != b):
            raise OutOfRangeError(f'circle axes {self.axes}: expected two distinct task axes '
                                  f'of the master, 0 to {x0.size - 1}')
        if not (self.radius_m >= 0.0 and self.period_s > 0.0):
            raise OutOfRangeError(f'circle radius_m = {self.radius_m}, period_s = '
                                  f'{self.period_s}: expected >= 0 m and > 0 s')
        t = grid.times()
        w = 2.0 * np.pi / self.period_s
        x = np.tile(x0, (t.size, 1))
        xd = np.zeros_like(x)
        x[:, a] += self.radius_m * (np.cos(w * t) - 1.0)
        x[:, b] += self.radius_m * np.sin(w * t)
        xd[:, a] = -self.radius_m * w * np.sin(w * t)
        xd[:, b] = self.radius_m * w * np.cos(w * t)
        return TaskPath(x=x, xd=xd)


def intended_path(master: RobotModel, q0: FloatArray, qd0: FloatArray, force: Profile,
                  grid: SampleGrid, *, substeps: int = 1, circle: CirclePath | None = None
                  ) -> ReferencePath | TaskPath:
    """The operator's intended path on ``grid``: ``circle``'s from the hand's start, or
    without one the master's own under ``force`` (:func:`reference_path`)."""
    if circle is None:
        return reference_path(master, q0, qd0, force, grid, substeps=substeps)
    return circle.build(master, q0, grid)


class HumanArm:
    """The impedance term of the operator's force (module docstring) at each sample.

    :param master: the master's model (its forward kinematics and Jacobian).
    :param params: ``K_h``, ``B_h``.
    :param path: the intended joint path (the hand path is its forward kinematics), or the
        intended hand path itself (:class:`TaskPath`).
    """

    def __init__(self, master: RobotModel, params: HumanArmParams,
                 path: ReferencePath | TaskPath) -> None:
        self.params = params
        self.path = path
        self._task = (tuple(tuple(r) for r in path.x.tolist()),
                      tuple(tuple(r) for r in path.xd.tolist())) if isinstance(
                          path, TaskPath) else None
        self._fk_c = component_form(master, 'forward_kinematics')
        self._jac_c = component_form(master, 'jacobian')

    def _hand(self, q: Vec, qd: Vec) -> tuple[Vec, Vec, tuple[Vec, ...]]:
        J = self._jac_c(q)
        x = self._fk_c(q)
        xd = tuple([sum(J[i][j] * qd[j] for j in range(len(qd))) for i in range(len(J))])
        return x, xd, J

    def torque_c(self, k: int, q: Vec, qd: Vec) -> tuple[Vec, Vec]:
        """``(τ_h, F_imp)``: the joint torque ``Jᵀ F_imp`` of the impedance term at sample
        ``k`` and the task-space force ``F_imp = K_h (x_d - x) + B_h (ẋ_d - ẋ)``, N m and N."""
        p = self.params
        x, xd, J = self._hand(q, qd)
        if self._task is not None:
            xr, xdr = self._task[0][k], self._task[1][k]
        else:
            assert isinstance(self.path, ReferencePath)
            xr, xdr, _ = self._hand(split(self.path.q[k]), split(self.path.qd[k]))
        F = tuple([p.stiffness_N_per_m * (a - b) + p.damping_Ns_per_m * (c - d)
                   for a, b, c, d in zip(xr, x, xdr, xd)])
        tau = tuple([sum(J[i][j] * F[i] for i in range(len(F))) for j in range(len(q))])
        return tau, F

    def torque(self, k: int, q: FloatArray, qd: FloatArray) -> FloatArray:
        """:meth:`torque_c`'s ``τ_h`` as an array, N m."""
        return join(self.torque_c(k, split(np.asarray(q, dtype=float)),
                                  split(np.asarray(qd, dtype=float)))[0])
