"""Offline simulation of the whole loop: human force → master → TTC ← NDOB ← slave.

Discrete mode (:func:`simulate_discrete`) is exactly the scheme of the ROS graph in
lockstep: every ``period`` the state is sampled at ``t_k``; the master first moves from ``t_{k-1}``
to ``t_k`` under the human force ramped from sample ``F_{k-1}`` to ``F_k`` (first-order hold,
see :class:`~teleop_ndob_ros.core.plant.SimulatedArm`) and its ``q̈_m,k`` follows from its
state and ``F_k``; the NDOB updates from the new slave sample and the torque
applied over the last period; the TTC computes ``τ_k`` from the samples at ``t_k``; then the
slave is integrated over ``[t_k, t_k+1]`` with ``τ`` held (RK4), the disturbance ``d(t)``
acting continuously. ``delay_steps = N`` applies ``τ_{k-N}``
instead (zero before the first command), modelling a real-time graph's latency.

Continuous mode (:func:`simulate_continuous`) integrates master, slave and observer state
together with ``scipy.integrate.solve_ivp`` (DOP853, tight tolerances) and no sampling: the
fidelity reference.

The NDOB always runs; ``use_observer`` says whether the TTC cancels its estimate, so the
"without observer" run still reports how well the disturbance *would* have been estimated.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .bilateral import BilateralMaster, FeedbackSetup
from .blas import with_one_blas_thread
from .errors import DivergenceError, OutOfRangeError
from .grid import SampleGrid
from .human import HumanArm, intended_path
from .limits import JointLimits
from .linalg import Vec, clip_c, join, split
from .momentum import OBSERVERS, MomentumObserver, ObserverSet
from .ndob import NonlinearDisturbanceObserver
from .plant import SimulatedArm, can_step_pair, joint_torque_from_tip_force, step_pair_c
from .prediction import LinkedMaster, MasterLinkSetup
from .profiles import Profile, disturbance_at, disturbance_at_c, value_form
from .robot import RobotModel
from .ttc import TrajectoryTrackingController
from .validation import FloatArray


@dataclass(frozen=True)
class LoopSetup:
    """Everything one closed-loop run needs, as core objects. SI units."""

    master: RobotModel
    slave: RobotModel
    ndob_model: RobotModel
    ttc_model: RobotModel
    L: FloatArray
    p1: FloatArray
    p2: FloatArray
    human_force: Profile
    disturbance: Profile
    q0_master: FloatArray
    qd0_master: FloatArray
    q0_slave: FloatArray
    qd0_slave: FloatArray
    rate_hz: float = 1000.0
    duration_s: float = 60.0
    use_observer: bool = True
    substeps_master: int = 1
    substeps_slave: int = 1
    slave_torque_limit_Nm: FloatArray | None = None
    ttc_torque_limit_Nm: FloatArray | None = None
    delay_steps: int = 0
    max_state_norm: float = 1e6
    #: joint position and velocity limits of the slave (a URDF's), checked every sample
    slave_limits: JointLimits | None = None
    #: which observers run (:data:`~.momentum.OBSERVERS`) and whose estimate the TTC
    #: cancels and the master feels; ``momentum_gain``: K_O, 1/s (scalar or per joint)
    observer: str = 'ndob'
    estimate_used: str = 'ndob'
    momentum_gain: object = 10.0
    #: the estimate the master feels (force feedback); None: ``estimate_used``
    estimate_felt: str | None = None
    #: force feedback to the master and the operator's impedance; None: unilateral (paper)
    feedback: FeedbackSetup | None = None
    #: the master's samples cross a link to the TTC (core/prediction.py); None: direct
    master_link: MasterLinkSetup | None = None

    @property
    def grid(self) -> SampleGrid:
        """The run's sample grid (scenario time: sample 0 at t = 0)."""
        return SampleGrid.of(self.rate_hz, self.duration_s)

    @property
    def period_ns(self) -> int:
        """The sample period, ns (rounded, :func:`~.grid.period_ns_for`)."""
        return self.grid.period_ns

    @property
    def steps(self) -> int:
        """Number of periods; the run has ``steps + 1`` samples, ``t = 0 … duration``."""
        return self.grid.steps


@dataclass
class SimResult:
    """Sampled signals, one row per sample ``k = 0 … steps``; columns are joints."""

    t: FloatArray
    q_m: FloatArray
    qd_m: FloatArray
    qdd_m: FloatArray
    force: FloatArray
    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    tau_applied: FloatArray
    d: FloatArray
    d_hat: FloatArray
    meta: dict[str, object] = field(default_factory=dict)
    #: further signals ``(samples, n)``: ``d_hat_<observer>`` per observer that ran, and the
    #: bilateral record (:attr:`~.bilateral.BilateralMaster.LOG_NAMES`)
    extras: dict[str, FloatArray] = field(default_factory=dict)

    @classmethod
    def from_rows(cls, t: FloatArray, rows: FloatArray, applied: FloatArray, n: int,
                  meta: dict[str, object]) -> SimResult:
        """From the loop's samples: ``rows`` ``(samples, 8n + m)`` in the order of
        :meth:`LoopSink.sample` (``x_m, q̈_m, F_H, x, τ, d, d̂``; ``m`` the human force's
        dimension) and ``applied`` ``(samples - 1, n)``: the torque held after each sample
        but the last (NaN there)."""
        m = rows.shape[1] - 8 * n
        cols: dict[str, FloatArray] = {}
        i = 0
        for name, width in (('q_m', n), ('qd_m', n), ('qdd_m', n), ('force', m), ('q', n),
                            ('qd', n), ('tau', n), ('d', n), ('d_hat', n)):
            cols[name] = np.ascontiguousarray(rows[:, i:i + width])
            i += width
        tau_applied = _alloc(rows.shape[0], n)
        tau_applied[:applied.shape[0]] = applied
        return cls(t=t, tau_applied=tau_applied, meta=meta, **cols)  # type: ignore[arg-type]


def _alloc(n_samples: int, n: int) -> FloatArray:
    return np.full((n_samples, n), np.nan)


def make_observer(setup: LoopSetup) -> NonlinearDisturbanceObserver | ObserverSet:
    """The NDOB alone (the paper's loop), or an :class:`~.momentum.ObserverSet`."""
    if setup.observer not in OBSERVERS:
        raise OutOfRangeError(f'observer = {setup.observer!r}: expected one of {OBSERVERS}')
    felt = setup.estimate_felt or setup.estimate_used
    if setup.observer == 'ndob' and setup.estimate_used == 'ndob' and felt == 'ndob':
        return NonlinearDisturbanceObserver(setup.ndob_model, setup.L)
    ndob = (None if setup.observer == 'momentum'
            else NonlinearDisturbanceObserver(setup.ndob_model, setup.L))
    mom = (None if setup.observer == 'ndob'
           else MomentumObserver(setup.ndob_model, setup.momentum_gain))
    return ObserverSet(ndob, mom, setup.estimate_used, felt=felt)


def make_bilateral(setup: LoopSetup) -> BilateralMaster | None:
    """The master's feedback hook for :func:`run_loop`, or None (unilateral)."""
    fb = setup.feedback
    if fb is None:
        return None
    grid = setup.grid
    path = intended_path(setup.master, setup.q0_master, setup.qd0_master, setup.human_force,
                         grid, substeps=setup.substeps_master, circle=fb.intended)
    return BilateralMaster(fb, HumanArm(setup.master, fb.human, path), setup.master.n, grid,
                           master=setup.master, slave=setup.ndob_model)


def make_controller(setup: LoopSetup) -> TrajectoryTrackingController:
    return TrajectoryTrackingController(setup.ttc_model, setup.p1, setup.p2,
                                        use_observer=setup.use_observer,
                                        torque_limit_Nm=setup.ttc_torque_limit_Nm)


def saturate(tau: FloatArray, limit: FloatArray | None) -> FloatArray:
    """Slave-side torque saturation at ``±limit`` (per joint), N m: :func:`~.linalg.clip_c`,
    as the loop applies it."""
    if limit is None:
        return tau
    return join(clip_c(split(np.asarray(tau, dtype=float)), split(np.asarray(limit, dtype=float))))


class LoopSink(Protocol):
    """What :func:`run_loop` reports each sample to (components as in :mod:`.linalg`)."""

    def sample(self, k: int, t: float, x_m: Vec, qdd_m: Vec, force: Vec, x: Vec, tau: Vec,
               d: Vec, d_hat: Vec) -> None:
        """Sample ``k`` at ``t``: master state ``[q_m, q̇_m]``, ``q̈_m``, ``F_H``, slave state
        ``[q, q̇]``, the command ``τ_k``, the true ``d(t_k)`` and the estimate ``d̂_k``."""
        ...

    def applied(self, k: int, tau_applied: Vec) -> None:
        """The torque held on the slave over ``[t_k, t_k+1]`` (after delay and saturation)."""
        ...

    def check(self, k: int, t: float, x_m: Vec, x: Vec) -> None:
        """After the slave moved to ``t_k+1``: raise (or mark members) on divergence."""
        ...


def run_loop(setup: LoopSetup, master: SimulatedArm, slave: SimulatedArm,
             observer: NonlinearDisturbanceObserver | ObserverSet,
             controller: TrajectoryTrackingController, sink: LoopSink,
             bilateral: BilateralMaster | None = None) -> LinkedMaster | None:
    """The sampled loop, exactly as the lockstep graph runs it (see module docstring), in
    component form: with float components it is one run, with array components (batched
    gains, profiles or initial states) a batch of runs; :func:`simulate_discrete` and
    :func:`~teleop_ndob_ros.core.batch.simulate_batch` both run this one loop. With
    ``bilateral`` the master gets its torque ``τ_h + τ_fb`` at each sample, held over the next
    period (:mod:`.bilateral`)."""
    n = setup.slave.n
    grid = setup.grid
    h = grid.h_s
    N = grid.steps
    times = grid.times().tolist()  # t_k as floats, each from SampleGrid.t_of's formula
    human_force = value_form(setup.human_force)
    disturbance = disturbance_at_c(setup.disturbance)  # d(t, q): a wrench depends on q
    limit = (None if setup.slave_torque_limit_Nm is None
             else split(np.asarray(setup.slave_torque_limit_Nm, dtype=float)))
    zero: Vec = (0.0,) * n
    delay = setup.delay_steps
    limits_ = setup.slave_limits
    if not 0 <= delay <= N:
        raise OutOfRangeError(f"delay_steps = {delay}: expected 0 to the run's {N} steps (a "
                              'longer delay never delivers a command)')
    # Commands in flight, oldest first: a ring of at most delay + 1 entries (appending and
    # taking from a deque is O(1); zero is applied until the first command comes out).
    pending: deque[Vec] = deque()
    tau_applied = zero
    force = human_force(0.0)
    t_prev = 0.0
    linked = None if setup.master_link is None else setup.master_link.start(n)
    # The master's move over [t_k, t_k+1] (at the top of sample k + 1) and the slave's (at
    # the end of sample k) share the period and nothing in between reads them: two URDF arms
    # on arrays then take one stacked RK4 (plant.step_pair_c, the same bits as two steps).
    paired = can_step_pair(master, slave)
    # ... and the TTC then takes the master's and the observer's arrays (no conversion)
    arrays = (paired and linked is None and controller.takes_arrays
              and isinstance(observer, NonlinearDisturbanceObserver))
    force_next = force
    for k in range(N + 1):
        t = times[k]
        if k > 0:  # the master moves from t_{k-1} to t_k under F_H ramped F_{k-1} -> F_k
            force_prev, force = force, (force_next if paired else human_force(t))
            if not paired:
                master.step_c(t_prev, force_prev, h, force)
        x = slave.xc
        q, qd = x[:n], x[n:]
        if k == 0:
            d_hat = observer.reset_c(q, qd)
        else:
            d_hat = observer.update_c(q, qd, tau_applied, h)
        x_m = master.xc
        if bilateral is not None:  # the master feels the estimate named estimate_felt
            felt = observer.felt if isinstance(observer, ObserverSet) else d_hat
            master.joint_torque_c = bilateral.torque_c(k, x_m, x, felt)
        qdd_m = master.acceleration_c(t, force)
        if arrays:
            qa_m, qda_m, qdda_m = master.arrays_of(qdd_m)
            tau = controller.torque_c(q, qd, qa_m, qda_m, qdda_m,
                                      observer.estimate_array(d_hat))  # type: ignore[union-attr]
        elif linked is None:
            tau = controller.torque_c(q, qd, x_m[:n], x_m[n:], qdd_m, d_hat)
        else:  # the reference that crossed the link (core/prediction.py)
            r = linked.step(k * grid.period_ns, np.array(x_m[:n]), np.array(x_m[n:]),
                            np.array(qdd_m), np.array(q))
            tau = controller.torque_c(q, qd, split(r[0]), split(r[1]), split(r[2]), d_hat)
        sink.sample(k, t, x_m, qdd_m, force, x, tau, disturbance(t, q), d_hat)
        if k == N:
            break
        pending.append(tau)
        tau_applied = pending.popleft() if len(pending) > delay else zero
        if limit is not None:
            tau_applied = clip_c(tau_applied, limit)
        sink.applied(k, tau_applied)
        if paired:  # the master's move of the top of sample k + 1, with the slave's
            force_next = human_force(times[k + 1])
            step_pair_c(master, slave, t, force, force_next, tau_applied, h)
        else:
            slave.step_c(t, tau_applied, h)
        sink.check(k, t, master.xc, slave.xc)
        if limits_ is not None:
            limits_.check_c(times[k + 1], slave.xc)
        t_prev = t
    return linked  # what crossed the link, when there was one


class _Recorder:
    """Keeps every sample of one run (float components) for :class:`SimResult`."""

    def __init__(self, max_state_norm: float) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.applied_rows: list[Vec] = []
        self.limit = max_state_norm

    def sample(self, k: int, t: float, x_m: Vec, qdd_m: Vec, force: Vec, x: Vec, tau: Vec,
               d: Vec, d_hat: Vec) -> None:
        self.rows.append(x_m + qdd_m + force + x + tau + d + d_hat)

    def applied(self, k: int, tau_applied: Vec) -> None:
        self.applied_rows.append(tau_applied)

    def check(self, k: int, t: float, x_m: Vec, x: Vec) -> None:
        lim = self.limit
        # A NaN or inf makes the sum non-finite; max(|x|) is then the envelope test.
        if math.isfinite(sum(x)) and max(map(abs, x)) <= lim and math.isfinite(sum(x_m)):
            return
        raise DivergenceError(
            f'the state left its envelope at t = {t:.6f} s: slave x = {list(x)}, '
            f'master x = {list(x_m)} (limit |x| <= {lim})')


@with_one_blas_thread
def simulate_discrete(setup: LoopSetup) -> SimResult:
    """The sampled loop, exactly as the lockstep graph runs it (see module docstring)."""
    n = setup.slave.n
    master = SimulatedArm(setup.master, setup.q0_master, setup.qd0_master,
                          substeps=setup.substeps_master, input_kind='tip_force')
    slave = SimulatedArm(setup.slave, setup.q0_slave, setup.qd0_slave,
                         substeps=setup.substeps_slave, disturbance=setup.disturbance)
    rec = _Recorder(setup.max_state_norm)
    observer = make_observer(setup)
    bilateral = make_bilateral(setup)
    linked = run_loop(setup, master, slave, observer, make_controller(setup), rec, bilateral)
    applied = np.array(rec.applied_rows, dtype=float).reshape(-1, n)
    meta: dict[str, object] = {'mode': 'discrete', 'rate_hz': setup.rate_hz,
                               'delay_steps': setup.delay_steps,
                               'estimate_felt': setup.estimate_felt or setup.estimate_used}
    if linked is not None:
        meta['master_link'] = linked
    res = SimResult.from_rows(setup.grid.times(), np.array(rec.rows, dtype=float), applied, n,
                              meta)
    if isinstance(observer, ObserverSet):
        res.extras.update({f'd_hat_{k}': np.array(v, dtype=float).reshape(-1, n)
                           for k, v in observer.history.items()})
    if bilateral is not None:
        res.extras.update(bilateral.arrays())
    return res


@with_one_blas_thread
def simulate_continuous(setup: LoopSetup, *, rtol: float = 1e-10,
                        atol: float = 1e-10) -> SimResult:
    """The continuous-time closed loop (no sampling, no delay), sampled at the same times."""
    n = setup.slave.n
    if setup.observer != 'ndob' or setup.feedback is not None:
        raise OutOfRangeError(f'the continuous reference runs the NDOB alone, unilateral: got '
                              f'observer = {setup.observer!r}, feedback = {setup.feedback}')
    observer = NonlinearDisturbanceObserver(setup.ndob_model, setup.L)
    controller = make_controller(setup)
    N = setup.steps
    t_eval = setup.grid.times()
    lim = setup.slave_torque_limit_Nm

    def signals(t: float, x: FloatArray) -> tuple[FloatArray, ...]:
        qm, qdm, q, qd, delta = (x[0:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n],
                                 x[4 * n:5 * n])
        force = setup.human_force.value(t)
        qdd_m = setup.master.forward_dynamics(
            qm, qdm, joint_torque_from_tip_force(setup.master, qm, force))
        d_hat = observer.estimate(delta, q, qd)
        tau = saturate(controller.torque(q, qd, qm, qdm, qdd_m, d_hat), lim)
        d = disturbance_at(setup.disturbance, t, q)
        qdd = setup.slave.forward_dynamics(q, qd, tau + d)
        return qm, qdm, qdd_m, force, q, qd, qdd, tau, d, d_hat, delta

    def rhs(t: float, x: FloatArray) -> FloatArray:
        _qm, qdm, qdd_m, _, q, qd, qdd, tau, _, _, delta = signals(t, x)
        return np.concatenate((qdm, qdd_m, qd, qdd, observer.rhs(delta, q, qd, tau)))

    q0 = np.asarray(setup.q0_slave, dtype=float)
    qd0 = np.asarray(setup.qd0_slave, dtype=float)
    delta0 = -observer.p(q0, qd0)  # d̂(0) = 0, as in the discrete run
    x0 = np.concatenate((setup.q0_master, setup.qd0_master, q0, qd0, delta0))
    from scipy.integrate import solve_ivp  # 0.5 s to import: only for this reference

    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), x0, method='DOP853', t_eval=t_eval,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise DivergenceError(f'continuous reference failed: {sol.message}')
    res = SimResult(t=t_eval, q_m=_alloc(N + 1, n), qd_m=_alloc(N + 1, n),
                    qdd_m=_alloc(N + 1, n),
                    force=_alloc(N + 1, len(setup.human_force.value(0.0))),
                    q=_alloc(N + 1, n),
                    qd=_alloc(N + 1, n), tau=_alloc(N + 1, n), tau_applied=_alloc(N + 1, n),
                    d=_alloc(N + 1, n), d_hat=_alloc(N + 1, n))
    for k in range(N + 1):
        qm, qdm, qdd_m, force, q, qd, _, tau, d, d_hat, _ = signals(t_eval[k], sol.y[:, k])
        res.q_m[k], res.qd_m[k], res.qdd_m[k], res.force[k] = qm, qdm, qdd_m, force
        res.q[k], res.qd[k], res.tau[k], res.tau_applied[k] = q, qd, tau, tau
        res.d[k], res.d_hat[k] = d, d_hat
    res.meta = {'mode': 'continuous', 'rtol': rtol, 'atol': atol, 'nfev': int(sol.nfev)}
    return res
