"""Bilateral tele-operation offline: the operator feels the slave's estimated disturbance.

The estimate ``d̂`` of the slave's observer travels back to the master over a
``slave→master`` path: a delay of ``D`` whole samples, or the seeded link model of
:mod:`.link` (delay, jitter, loss, read at the sample stamps as in lockstep; a lost packet
leaves the last value held). It is applied to the master in joint space, the arms being
kinematically identical::

    τ_fb,k = K_f d̂_{k-D}                          (force feedback, 0 before the first arrives)

(``space='task'``, arms whose joints differ, e.g. URDF arms: the end-effector force that
explains ``d̂`` at the slave, ``F = (J_s(q_s)ᵀ)⁺ d̂``, least squares, is sent and applied
through the master's Jacobian, ``τ_fb = K_f J_m(q_m)ᵀ F``; for identical arms in the same
configuration with square ``J`` this is the joint-space form), with the sign that makes the
master feel the torque the slave's environment exerts: the
master's equation is ``M_m q̈_m + C_m = Jᵀ F_h + τ_fb``. (The issue writes ``-K_f d̂``: that is
the torque the operator must add to hold the handle, ``τ_felt`` below.) Optionally the
passivity controller of :mod:`.tdpa` acts on ``τ_fb`` per joint. The operator is the
impedance of :mod:`.human`; what the hand feels is ``τ_felt = -τ_h`` (the impedance's
reaction), which at a standstill balances the feedback: ``τ_felt → K_f d`` as ``d̂ → d``.

:class:`BilateralMaster` is the loop's hook (:func:`~.simulation.run_loop`): at each sample
it returns the extra joint torque held on the master over the next period and records the
transparency and energy signals (:attr:`log`).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .errors import CoreError, OutOfRangeError
from .grid import SampleGrid
from .human import CirclePath, HumanArm, HumanArmParams
from .linalg import Vec, join, split
from .link import LinkModel, LinkSettings
from .robot import RobotModel
from .tdpa import TDPA_MODES, PassivityController
from .validation import FloatArray


@dataclass(frozen=True)
class FeedbackSetup:
    """Force feedback and the operator model of one offline run (module docstring)."""

    gain: float = field(default=0.0, metadata={
        'description': 'force-feedback gain K_f (N m on the master per N m of d̂)',
        'range': (0.0, 10.0)})
    delay_steps: int = field(default=0, metadata={
        'description': 'slave→master delay of d̂, whole samples', 'range': (0, 10**7)})
    tdpa: str = field(default='off', metadata={
        'description': "passivity control on the feedback channel: 'off', 'one_port', "
                       "'two_port'"})
    human: HumanArmParams = field(default_factory=HumanArmParams)
    #: ``'joint'``: ``τ_fb = K_f d̂``; ``'task'``: through the Jacobians (module docstring)
    space: str = field(default='joint', metadata={
        'description': "where d̂ is reflected: 'joint' or 'task' (through the Jacobians)"})
    #: the slave→master link (:mod:`.link`) instead of the delay line; ``link_seed`` its seed
    link: LinkSettings | None = None
    link_seed: int = 0
    #: the operator's intended hand path in task space (:class:`~.human.CirclePath`); None:
    #: the master's own (45) path (:func:`~.human.reference_path`)
    intended: CirclePath | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.gain <= 10.0:
            raise OutOfRangeError(f'feedback gain K_f = {self.gain}: expected 0 to 10')
        if self.delay_steps < 0:
            raise OutOfRangeError(f'feedback delay_steps = {self.delay_steps}: expected >= 0')
        if self.space not in ('joint', 'task'):
            raise OutOfRangeError(f"feedback space = {self.space!r}: expected 'joint' or "
                                  "'task'")
        if self.tdpa not in TDPA_MODES:
            raise OutOfRangeError(f'tdpa = {self.tdpa!r}: expected one of {TDPA_MODES}')


class JointSpring:
    """A passive environment on the slave: a joint-space spring ``d = -K_e (q - q_c)``,
    N m (a stiff wall at ``q_c``, the classic case where delayed force feedback goes
    unstable). A disturbance with state, like :class:`~.profiles.WrenchDisturbance`."""

    def __init__(self, stiffness_Nm_per_rad: object, centre_rad: object) -> None:
        self.K = np.asarray(stiffness_Nm_per_rad, dtype=float)
        self.q_c = np.asarray(centre_rad, dtype=float)
        self._K = tuple(float(k) for k in np.broadcast_to(self.K, self.q_c.shape))
        self._c = tuple(float(c) for c in self.q_c)

    def value_at_c(self, t: float, q: Vec) -> Vec:
        return tuple([-k * (a - c) for k, a, c in zip(self._K, q, self._c)])

    def value_at(self, t: float, q: FloatArray) -> FloatArray:
        return join(self.value_at_c(t, split(np.asarray(q, dtype=float))))

    def value(self, t: float) -> FloatArray:
        raise CoreError('a spring environment depends on the configuration: expected '
                        'value_at(t, q)')

    def derivative(self, t: float) -> FloatArray:
        raise CoreError('a spring environment depends on the configuration: its rate has no '
                        'time-only form')


class BilateralMaster:
    """The master's extra torque ``τ_h + τ_fb`` at each sample, and its record.

    :param setup: gain, delay, TDPA, the operator.
    :param human: the operator's impedance about the intended path.
    :param n: joints; ``grid``: the run's samples.
    :param human: None on a master that receives ``τ_h`` (the ROS graph's ``master_sim``,
        which calls :meth:`feedback` only).
    """

    LOG_NAMES = ('tau_fb', 'tau_felt', 'energy_W', 'alpha', 'energy_dissipated')

    def __init__(self, setup: FeedbackSetup, human: HumanArm | None, n: int, grid: SampleGrid,
                 *, master: RobotModel | None = None, slave: RobotModel | None = None,
                 keep_log: bool = True) -> None:
        h_s = grid.h_s
        self.setup = setup
        self._human = human
        self.keep_log = keep_log  # the ROS master publishes each sample instead
        self.n = n
        self.h = h_s
        self.period_ns = grid.period_ns
        self._held_seq = -1
        self._line: deque[tuple[FloatArray, FloatArray]] = deque()
        self._link: LinkModel[tuple[FloatArray, FloatArray]] | None = (
            None if setup.link is None else LinkModel(setup.link, setup.link_seed))
        self._task = setup.space == 'task'
        if self._task and (master is None or slave is None):
            raise CoreError("feedback space 'task' needs the master and slave models")
        width = (n if not self._task or master is None
                 else np.asarray(master.jacobian(np.zeros(n))).shape[0])
        self._held: tuple[FloatArray, FloatArray] = (np.zeros(width), np.zeros(n))
        self.tdpa = None if setup.tdpa == 'off' else PassivityController(n, h_s, setup.tdpa)
        self._master, self._slave = master, slave
        self.log: dict[str, list[FloatArray]] = {k: [] for k in self.LOG_NAMES}

    @property
    def human(self) -> HumanArm:
        """The operator's impedance (raises without one)."""
        if self._human is None:
            raise CoreError('this BilateralMaster has no operator model: expected '
                            'feedback() only, or a HumanArm')
        return self._human

    def torque_c(self, k: int, x_m: Vec, x_s: Vec, d_hat: Vec) -> Vec:
        """The joint torque held on the master over ``[t_k, t_k+1]``, N m: the operator's
        impedance ``τ_h`` plus :meth:`feedback`'s ``τ_fb``."""
        n = self.n
        tau_fb = self.feedback(k, x_m, x_s, d_hat)
        tau_h, _ = self.human.torque_c(k, x_m[:n], x_m[n:])
        self.log['tau_felt'].append(-join(tau_h))
        return self.combine(tau_h, tau_fb)

    @staticmethod
    def combine(tau_h: Vec, tau_fb: FloatArray) -> Vec:
        """``τ_h + τ_fb``, the master's extra joint torque, as the loop holds it, N m (the
        ROS master adds the operator's ``τ_h`` it receives the same way)."""
        return tuple([a + float(b) for a, b in zip(tau_h, tau_fb)])

    def feedback(self, k: int, x_m: Vec, x_s: Vec, d_hat: Vec, *,
                 now_ns: int | None = None) -> FloatArray:
        """``τ_fb`` at sample ``k``: ``d̂_k`` (with the slave state ``x_s``) sent over the
        slave→master path, what has arrived scaled by ``K_f``, passed through the passivity
        controller; records ``τ_fb`` and the TDPA energies (:attr:`log`), N m.

        :param now_ns: the link's time of sample ``k`` (default ``k`` periods, the sample
            stamps of lockstep and offline; realtime: the tick's ROS time)."""
        n, K_f = self.n, self.setup.gain
        qd_m = np.array(x_m[n:], dtype=float)
        dh = np.array(d_hat, dtype=float)
        e_in = (np.zeros(n) if self.tdpa is None
                else self.tdpa.slave_energy(K_f * dh * np.array(x_s[n:], dtype=float)))
        sent = dh
        if self._task and self._slave is not None:
            Js = np.asarray(self._slave.jacobian(np.array(x_s[:n], dtype=float)), dtype=float)
            sent = np.linalg.lstsq(Js.T, dh, rcond=None)[0]  # F = (J_sᵀ)⁺ d̂
        arrived, e_arrived = self._send_and_receive(
            k * self.period_ns if now_ns is None else now_ns, (sent, e_in))
        if self._task and self._master is not None:
            Jm = np.asarray(self._master.jacobian(np.array(x_m[:n], dtype=float)), dtype=float)
            arrived = Jm.T @ arrived  # τ = J_mᵀ F
        tau_fb = K_f * arrived
        if self.tdpa is not None:
            tau_fb = self.tdpa.step(tau_fb, qd_m, e_arrived)
        if self.keep_log:
            lg = self.log
            pc = self.tdpa
            lg['tau_fb'].append(tau_fb)
            lg['energy_W'].append(np.zeros(n) if pc is None else pc.W.copy())
            lg['alpha'].append(np.zeros(n) if pc is None else pc.alpha.copy())
            lg['energy_dissipated'].append(np.zeros(n) if pc is None else pc.E_pc.copy())
        return tau_fb  # type: ignore[no-any-return]

    def energies(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(W, α, E_PC)`` per joint after the last :meth:`feedback`: the observed energy
        (J), the damping added (N m s/rad) and the energy dissipated so far (J); zeros
        without TDPA."""
        pc = self.tdpa
        if pc is None:
            z = np.zeros(self.n)
            return z, z, z
        return pc.W.copy(), pc.alpha.copy(), pc.E_pc.copy()

    @property
    def link(self) -> LinkModel[tuple[FloatArray, FloatArray]] | None:
        """The slave→master link model (its counters), None on the loopback."""
        return self._link

    def set_gain(self, gain: float) -> None:
        """A new ``K_f`` from the next sample on (validated as :class:`FeedbackSetup`'s)."""
        self.setup = dataclasses.replace(self.setup, gain=float(gain))

    def _send_and_receive(self, now: int, packet: tuple[FloatArray, FloatArray]
                          ) -> tuple[FloatArray, FloatArray]:
        # The slave→master path: the newest packet that has arrived by now (ns), held (a
        # lost one leaves the last value).
        if self._link is None:
            self._line.append(packet)
            if len(self._line) > self.setup.delay_steps:
                self._held = self._line.popleft()
            return self._held
        self._link.send(now, packet)
        got = self._link.deliver(now)
        for seq, payload in got:  # a reordered older packet never replaces a newer one
            if seq > self._held_seq:
                self._held_seq, self._held = seq, payload
        return self._held

    def arrays(self) -> dict[str, FloatArray]:
        """The record, one ``(samples, n)`` array per :data:`LOG_NAMES` entry."""
        return {k: np.array(v, dtype=float).reshape(-1, self.n) for k, v in self.log.items()}
