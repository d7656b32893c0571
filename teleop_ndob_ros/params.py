"""Parameters: one frozen dataclass per node, with units in the field names.

Every field carries a ``description`` and, where one applies, a ``range`` (inclusive),
``choices`` or a fixed array ``size``. The same dataclasses are declared as ROS parameters
by :func:`teleop_ndob_ros.nodes.parameters.declare_params` (with ``ParameterDescriptor``\\ s),
filled from ``config/teleop.yaml`` by :mod:`teleop_ndob_ros.config` and turned into core
objects by :mod:`teleop_ndob_ros.scenario`. Nested dataclasses are flattened with dots,
the ROS 2 convention: ``arm.l1_m``, ``disturbance.kind``. Matrices are flat, row-major.

This module imports no rclpy. Longer than 400 lines because it is the one home of every
node's parameters, one dataclass each, and splitting it would scatter the ROS interface.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .core.human import INTENDED_PATHS, CirclePath, HumanArmParams
from .core.momentum import OBSERVERS
from .core.robot import TwoLinkParams
from .core.tdpa import TDPA_MODES

NODE_NAMES = ('human_force', 'master_sim', 'slave_sim', 'ndob', 'ttc', 'link')
PROFILE_KINDS = ('paper', 'constant', 'step', 'sinusoid', 'chirp', 'noise')
TIMING_MODES = ('lockstep', 'realtime')
ACCEL_SOURCES = ('topic', 'differentiate', 'zero')
#: the link's choices, as core/link.py and core/prediction.py spell them.
MASTER_PREDICTIONS = ('none', 'constant_velocity', 'constant_acceleration')
JITTER_KINDS = ('none', 'uniform', 'exponential')
LOSS_MODELS = ('bernoulli', 'gilbert_elliott')
#: ``robot.example``: URDFs from example-robot-data, and the paper's arm in config/urdf/.
ROBOT_EXAMPLES = ('ur5', 'panda', 'so101', 'z1', 'double_pendulum', 'paper_two_link')
#: Profile vectors: one value per component of the signal.
PROFILE_VECTORS = ('offset', 'amplitude', 'omega_rad_s', 'phase_rad', 'final', 'noise_sigma')
_Z6 = (0.0,) * 6  # a zero wrench
#: the estimates the ndob node can hand on (one observer's each)
ESTIMATES = ('ndob', 'momentum')


def _f(default: Any, description: str, **extra: Any) -> Any:
    meta = {'description': description, **extra}
    if isinstance(default, list | tuple):
        return field(default=tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ProfileParams:
    """A time profile (:mod:`teleop_ndob_ros.core.profiles`); values in N (force) or N m.

    ``kind``: ``paper`` is eq. (45) for the human force and eq. (47) for the disturbance;
    ``constant`` = offset; ``step`` = offset, then ``final`` from ``step_time_s`` (linear ramp
    over ``rise_time_s``); ``sinusoid`` = offset + amplitude sin(omega t + phase); ``chirp``
    = offset + amplitude sin(φ(t)), f0 -> f1 over chirp_duration_s; ``noise`` = offset +
    seeded band-limited noise of RMS noise_sigma.
    """

    kind: str = _f('paper', 'profile kind', choices=PROFILE_KINDS)
    offset: tuple[float, ...] = _f((0.0, 0.0), 'constant part (N or N m)', size=2)
    amplitude: tuple[float, ...] = _f((0.0, 0.0), 'sinusoid/chirp amplitude (N or N m)',
                                      size=2)
    omega_rad_s: tuple[float, ...] = _f((0.0, 0.0), 'sinusoid angular frequency (rad/s)',
                                        size=2, range=(0.0, 1e4))
    phase_rad: tuple[float, ...] = _f((0.0, 0.0), 'sinusoid phase (rad)', size=2)
    final: tuple[float, ...] = _f((0.0, 0.0), 'step: value after the step (N or N m)', size=2)
    step_time_s: float = _f(1.0, 'step: time of the step (s)', range=(0.0, 1e6))
    rise_time_s: float = _f(0.0, 'step: ramp duration; 0 is an ideal step (s)',
                            range=(0.0, 1e6))
    chirp_f0_hz: float = _f(0.05, 'chirp: start frequency (Hz)', range=(0.0, 1e3))
    chirp_f1_hz: float = _f(1.0, 'chirp: end frequency (Hz)', range=(0.0, 1e3))
    chirp_duration_s: float = _f(60.0, 'chirp: sweep duration (s)', range=(1e-6, 1e6))
    noise_sigma: tuple[float, ...] = _f((0.0, 0.0), 'noise: RMS per component (N or N m)',
                                        size=2, range=(0.0, 1e6))
    noise_cutoff_hz: float = _f(1.0, 'noise: band limit (Hz)', range=(1e-6, 1e3))
    noise_components: int = _f(32, 'noise: sinusoids per component', range=(1, 4096))
    seed: int = _f(0, 'noise: random seed', range=(0, 2**31 - 1))


@dataclass(frozen=True)
class RobotParams:
    """A serial arm from a URDF (:class:`teleop_ndob_ros.core.urdf.UrdfArm`, Pinocchio).

    Empty ``urdf`` and ``example``: the analytic two-link arm of ``arm.*`` / ``nominal.*``.
    On ``master_sim``, ``ndob`` and ``ttc``, keys left at their defaults are taken from
    ``slave_sim``'s robot (the master's payload excepted): one URDF for the whole rig.
    """

    urdf: str = _f('', 'URDF file of the arm; empty: robot.example or the analytic arm')
    example: str = _f('', 'a shipped URDF instead of a path (example-robot-data, and the '
                      "paper's arm in config/urdf/)", choices=('', *ROBOT_EXAMPLES))
    joints: tuple[str, ...] = _f((), 'controlled joints in command order; empty: every joint '
                                 'of the URDF not locked', size=None)
    locked_joints: tuple[str, ...] = _f((), 'joints held fixed (a gripper); every other '
                                        'uncontrolled joint is locked at its neutral value',
                                        size=None)
    locked_values: tuple[float, ...] = _f((), 'value of each locked joint, within its URDF '
                                          'limits (rad or m)', size=None)
    ee_frame: str = _f('', 'end-effector frame: forward kinematics, Jacobian, the human '
                       "force's point; empty: the URDF's last frame")
    task_axes: str = _f('xyz', "the human force at ee_frame: a force along these axes of the "
                        "world frame (N), 'wrench' [Fx, Fy, Fz, Tx, Ty, Tz] (N, N m), or "
                        "'joint' torques (N m, one per joint)",
                        choices=('xyz', 'xy', 'xz', 'yz', 'wrench', 'joint'))
    payload_kg: float = _f(0.0, 'point mass rigidly attached at payload_frame',
                           range=(0.0, 1e4))
    payload_frame: str = _f('', 'frame carrying the payload; empty: ee_frame')
    payload_offset_m: tuple[float, ...] = _f((0.0, 0.0, 0.0), 'payload position in that '
                                             'frame (m)', size=3, range=(-10.0, 10.0))
    gravity_mps2: tuple[float, ...] = _f((0.0, 0.0, -9.81), "gravity in the URDF's world "
                                         'frame (m/s^2)', size=3, range=(-100.0, 100.0))
    friction_Nms_per_rad: tuple[float, ...] = _f(
        (), 'viscous friction per controlled joint; empty: the URDF dynamics damping '
        '(N m s/rad)', size=None, range=(0.0, 1e4))
    angles: str = _f('relative', 'relative: URDF joint angles; absolute: link angles from the '
                     "base x axis (planar arms; the paper's coordinates)",
                     choices=('relative', 'absolute'))


@dataclass(frozen=True)
class CommonParams:
    """Values every node shares: the ``/**`` section of the YAML."""

    rate_hz: float = _f(1000.0, 'control and simulation rate (Hz)', range=(1.0, 20000.0))
    timing: str = _f('lockstep', 'lockstep: deterministic, /clock advances when the step '
                     'command arrived; realtime: every node on its own timer, stamps from '
                     'the ROS clock (system time)', choices=TIMING_MODES)
    joints: tuple[str, ...] = _f(('joint1', 'joint2'), 'slave joint names, in command order',
                                 size=2)
    master_joints: tuple[str, ...] = _f(('master_joint1', 'master_joint2'),
                                        'master joint names', size=2)
    start_time_s: float = _f(1.0, 'lockstep: sim time of sample 0 (s); > 0 so no stamp is '
                             'ever zero (realtime: rig/start_time instead)',
                             range=(1e-3, 1e6))
    duration_s: float = _f(60.0, 'run length (s)', range=(1e-3, 1e6))
    t_from_s: float = _f(10.0, 'metrics skip the transient before this time (s)',
                         range=(0.0, 1e6))
    rt_priority: int = _f(0, 'realtime: SCHED_FIFO priority of every thread of the rig '
                          "processes (as ros2_control's thread_priority, e.g. 50); 0: the "
                          'normal scheduler (nodes/rt.py)', range=(0, 99))
    cpu_affinity: str = _f('auto', "realtime: 'auto' places the robot side's processes on one "
                           "CPU and the controller side's on another, the runner on the rest "
                           "(with two CPUs, the controller side's), within the CPUs the run may "
                           "use (taskset -c chooses them); '': the system's placement "
                           '(nodes/rt.py)', choices=('', 'auto'))
    lockstep_sched: str = _f('normal', "lockstep: 'batch' runs every rig process on "
                             'SCHED_BATCH (no privilege needed): on an otherwise idle machine '
                             '1.1-1.5x faster, beside CPU-bound work 2.6-3.3x slower; '
                             "'normal': the normal scheduler (nodes/rt.py)",
                             choices=('normal', 'batch'))


def _core_field(dc: type, name: str) -> Any:
    """A core dataclass's field (its default, description and range): one definition."""
    f = dc.__dataclass_fields__[name]  # type: ignore[attr-defined]
    return field(default=f.default, metadata=f.metadata)


@dataclass(frozen=True)
class CircleParams:
    """``human_force.circle.*``: the hand circle of ``intended_path: circle``
    (:class:`~.core.human.CirclePath`, in the task axes x, y, from the hand's start)."""

    radius_m: float = _core_field(CirclePath, 'radius_m')
    period_s: float = _core_field(CirclePath, 'period_s')


@dataclass(frozen=True)
class HumanForceParams:
    """``human_force``: the operator's force on the master end-effector."""

    force: ProfileParams = field(default_factory=lambda: ProfileParams(kind='paper'))
    impedance: bool = _f(False, 'bilateral: the operator is an impedance about the intended '
                         'path (intended_path; publishes human/felt_torque); the params file '
                         'sets it from master_sim.feedback.enabled')
    hand: HumanArmParams = field(default_factory=HumanArmParams)
    intended_path: str = _f('model', "bilateral: the operator's intended motion, 'model' (the "
                            "path the force alone gives the master) or 'circle' (of the hand "
                            'in task space from its start, circle.*: URDF arms)',
                            choices=INTENDED_PATHS)
    circle: CircleParams = field(default_factory=CircleParams)


@dataclass(frozen=True)
class FeedbackParams:
    """``master_sim.feedback.*``: the slave's estimate ``d̂`` reflected to the master,
    ``τ_fb = K_f d̂`` (core/bilateral.py, docs/bilateral.md)."""

    enabled: bool = _f(False, 'bilateral: the master feels K_f d_hat (ndob/disturbance_'
                       'estimate) and the operator is an impedance (human_force.impedance)')
    gain: float = _f(0.0, 'force-feedback gain K_f (N m on the master per N m of d_hat)',
                     range=(0.0, 10.0), live=True)
    delay_steps: int = _f(0, 'slave->master delay of d_hat, whole samples (the loopback '
                          'path: with over_link and link.enabled, the link delays it)',
                          range=(0, 10**7))
    over_link: bool = _f(True, 'with link.enabled, d_hat returns over the link: the same '
                         'delay, jitter, loss as master->slave, its own draws (seed '
                         'link.seed + 1); false: the loopback path')
    tdpa: str = _f('off', 'time-domain passivity control on the feedback channel, per joint',
                   choices=TDPA_MODES)
    space: str = _f('joint', "where d_hat is reflected: 'joint', or 'task' (through the "
                    'Jacobians)', choices=('joint', 'task'))


@dataclass(frozen=True)
class MasterSimParams:
    """``master_sim``: the master arm, driven by ``J^T F_H`` (no motor torque)."""

    arm: TwoLinkParams = field(default_factory=TwoLinkParams)
    robot: RobotParams = field(default_factory=RobotParams)
    gravity_compensation: bool = _f(True, "URDF master: its motors cancel g(q) (a leader "
                                    "arm's usual mode), so only the human force moves it")
    q0_rad: tuple[float, ...] = _f((0.0, math.pi / 2), 'initial joint angles (rad)', size=2)
    qd0_rad_s: tuple[float, ...] = _f((0.0, 0.0), 'initial joint velocities (rad/s)', size=2)
    substeps: int = _f(1, 'RK4 steps per period', range=(1, 1000))
    start_from_slave: bool = _f(False, 'take the initial state from the first '
                                'slave/joint_states sample instead of q0/qd0 (set by run '
                                '--slave external): the first command is then no jump')
    home: bool = _f(False, 'before tele-operation, lead the slave from its first sample to '
                    'home_q_rad at home_speed_rad_s, then start there at rest (run --home)')
    home_q_rad: tuple[float, ...] = _f((0.0, math.pi / 2), 'the home pose (rad)', size=2,
                                       range=(-10.0, 10.0))
    home_speed_rad_s: float = _f(0.2, 'peak joint speed of the move home (rad/s)',
                                 range=(1e-3, 10.0))
    feedback: FeedbackParams = field(default_factory=FeedbackParams)


@dataclass(frozen=True)
class SlaveSimParams:
    """``slave_sim``: the *true* slave plant, with the injected disturbance and the safety
    a real driver must also have (saturation, command watchdog).

    The disturbance is ``disturbance`` (joint space, one component per joint) plus, on a
    URDF arm, ``Jᵀ(q) ee_wrench`` (``ee_wrench`` = ``[Fx, Fy, Fz, Tx, Ty, Tz]`` in N and N m at
    ``robot.ee_frame``, world axes; :class:`~teleop_ndob_ros.core.profiles.WrenchDisturbance`).
    """

    arm: TwoLinkParams = field(default_factory=lambda: TwoLinkParams(payload_kg=30.0))
    robot: RobotParams = field(default_factory=RobotParams)
    q0_rad: tuple[float, ...] = _f((0.0, math.pi / 2), 'initial joint angles (rad)', size=2)
    qd0_rad_s: tuple[float, ...] = _f((0.0, 0.0), 'initial joint velocities (rad/s)', size=2)
    substeps: int = _f(1, 'RK4 steps per period', range=(1, 1000))
    disturbance: ProfileParams = field(default_factory=lambda: ProfileParams(kind='paper'))
    ee_wrench: ProfileParams = field(default_factory=lambda: ProfileParams(
        kind='constant', offset=_Z6, amplitude=_Z6, omega_rad_s=_Z6, phase_rad=_Z6,
        final=_Z6, noise_sigma=_Z6))
    torque_limit_Nm: tuple[float, ...] = _f((1000.0, 1000.0),
                                            'saturation of the applied torque, per joint (N m)',
                                            size=2, range=(0.0, 1e6))
    command_timeout_s: float = _f(0.05, 'realtime: no valid command for this long -> '
                                  'watchdog torque (s)', range=(1e-4, 60.0))
    watchdog_damping_Nms_per_rad: tuple[float, ...] = _f(
        (50.0, 50.0), 'watchdog torque = -damping * qdot, a brake; 0 gives zero torque '
        '(N m s/rad)', size=2, range=(0.0, 1e4))


@dataclass(frozen=True)
class NdobParams:
    """``ndob``: the observer (10)-(15) on the *nominal* slave model."""

    L: tuple[float, ...] = _f((0.0, -1.0, 100.0, 10.0),
                              'observer gain L, row-major; -L must be Hurwitz (1/s)',
                              size=4, live=True)
    nominal: TwoLinkParams = field(default_factory=lambda: TwoLinkParams(payload_kg=30.0))
    robot: RobotParams = field(default_factory=RobotParams)
    gap_timeout_s: float = _f(0.05, 'samples further apart than this restart the observer '
                              'from the current state (s)', range=(1e-4, 60.0))
    max_estimate_Nm: float = _f(1e5, 'an estimate norm above this stops the run (N m)',
                                range=(1e-3, 1e12))
    observer: str = _f('ndob', 'the observers that run on the slave samples: ndob, momentum '
                       '(De Luca 2006) or both (docs/bilateral.md)', choices=OBSERVERS)
    estimate_used: str = _f('', 'the estimate the TTC cancels (ndob/disturbance_estimate): '
                            "ndob, momentum; '': the NDOB when it runs",
                            choices=('', *ESTIMATES))
    feedback_estimate: str = _f('', 'the estimate the master feels (ndob/feedback_estimate): '
                                "ndob, momentum; '': estimate_used", choices=('', *ESTIMATES))
    momentum_gain: float = _f(10.0, 'momentum observer gain K_O, every joint (1/s)',
                              range=(1e-6, 1e4))


@dataclass(frozen=True)
class TtcLinkParams:
    """``ttc.link.*``: the master reference across a link (docs/network.md)."""

    enabled: bool = _f(False, 'take the master from the link node (link/master/*) instead '
                       'of master/*; set by the runner from link.enabled')
    master_prediction: str = _f('none', "predict the master's present state from the "
                                'delayed sample: none, constant_velocity, '
                                'constant_acceleration', choices=MASTER_PREDICTIONS, live=True)
    master_timeout_s: float = _f(0.1, 'the newest master sample older than this: hold its '
                                 'position at zero velocity and acceleration (s)',
                                 range=(1e-4, 60.0), live=True)
    master_blend_s: float = _f(0.1, 'at a hold or a resume the reference jump fades in over '
                               'this long, so the torque does not step (s); 0: no blend',
                               range=(0.0, 10.0), live=True)


@dataclass(frozen=True)
class LinkParams:
    """``link``: the network link from the master side to the slave side
    (core/link.py, docs/network.md). One packet is one master sample."""

    enabled: bool = _f(False, 'run the link node; the ttc then takes the master from it')
    seed: int = _f(0, "the link's random seed (loss, jitter)", range=(0, 2 ** 31 - 1))
    delay_ms: float = _f(0.0, 'fixed one-way delay (ms); lockstep: read at the next sample',
                         range=(0.0, 60000.0), live=True)
    jitter: str = _f('none', 'jitter added to the delay: none, uniform on [0, jitter_ms], '
                     'exponential of mean jitter_ms', choices=JITTER_KINDS, live=True)
    jitter_ms: float = _f(0.0, 'jitter scale (ms)', range=(0.0, 60000.0), live=True)
    loss_model: str = _f('bernoulli', 'bernoulli (loss_pct) or gilbert_elliott (ge_*)',
                         choices=LOSS_MODELS, live=True)
    loss_pct: float = _f(0.0, 'Bernoulli loss probability per sample (%)',
                         range=(0.0, 100.0), live=True)
    ge_p_good_bad: float = _f(0.0, 'Gilbert-Elliott Good -> Bad probability per sample',
                              range=(0.0, 1.0), live=True)
    ge_p_bad_good: float = _f(1.0, 'Gilbert-Elliott Bad -> Good probability per sample',
                              range=(0.0, 1.0), live=True)
    ge_loss_good: float = _f(0.0, 'loss probability in Good', range=(0.0, 1.0), live=True)
    ge_loss_bad: float = _f(1.0, 'loss probability in Bad', range=(0.0, 1.0), live=True)
    in_order: bool = _f(True, 'FIFO link; false: jitter larger than a period reorders '
                        'samples', live=True)
    bandwidth_kbps: float = _f(0.0, 'wire rate cap (kbit/s); 0: none', range=(0.0, 1e9),
                               live=True)
    packet_bytes: int = _f(400, 'size of one sample on the wire, for the cap (bytes)',
                           range=(1, 65536), live=True)
    netem: bool = _f(False, 'run --hosts netns: also apply delay, jitter and loss with tc '
                     'netem on the veth (where the kernel has netem)')


@dataclass(frozen=True)
class TtcParams:
    """``ttc``: the tracking controller (20) on the *nominal* slave model."""

    p1: tuple[float, ...] = _f((10.0, 0.0, 0.0, 10.0), 'velocity-error gain p1, row-major '
                               '(1/s)', size=4, live=True)
    p2: tuple[float, ...] = _f((10.0, 0.0, 0.0, 10.0), 'position-error gain p2, row-major '
                               '(1/s^2)', size=4, live=True)
    nominal: TwoLinkParams = field(default_factory=lambda: TwoLinkParams(payload_kg=30.0))
    robot: RobotParams = field(default_factory=RobotParams)
    use_observer: bool = _f(True, 'cancel the NDOB estimate (false: the paper without-'
                            'observer case, d_hat = 0)')
    master_acceleration_source: str = _f(
        'topic', 'topic: master/joint_accelerations; differentiate: filtered derivative of '
        'master velocity; zero', choices=ACCEL_SOURCES)
    accel_filter_hz: float = _f(50.0, 'cut-off of the differentiate filter (Hz)',
                                range=(0.01, 1e4))
    torque_limit_Nm: tuple[float, ...] = _f((1000.0, 1000.0),
                                            'clip of the commanded torque, per joint (N m)',
                                            size=2, range=(0.0, 1e6))
    position_lower_rad: tuple[float, ...] = _f(
        (-1e6, -1e6), 'the run stops when a slave joint goes below this; a URDF arm: its '
        'lower limits, a config may only raise them; -1e6: no limit (rad)', size=2,
        range=(-1e6, 1e6))
    position_upper_rad: tuple[float, ...] = _f(
        (1e6, 1e6), 'the run stops when a slave joint goes above this; a URDF arm: its upper '
        'limits, a config may only lower them; 1e6: no limit (rad)', size=2,
        range=(-1e6, 1e6))
    velocity_limit_rad_s: tuple[float, ...] = _f(
        (1e6, 1e6), 'the run stops when a slave joint turns faster; a URDF arm: its velocity '
        'limits, a config may only lower them; 1e6: no limit (rad/s)', size=2,
        range=(0.0, 1e6))
    state_timeout_s: float = _f(0.1, 'realtime: stop commanding when master or slave state '
                                'is older than this (s)', range=(1e-4, 60.0))
    max_state_norm: float = _f(1e4, 'a slave state norm |[q, qdot]| above this stops the '
                               'run', range=(1e-3, 1e12))
    link: TtcLinkParams = field(default_factory=TtcLinkParams)


#: Arrays whose length the robot sets, per section (``common`` or a node): ``'n'`` one value
#: per joint, ``'n*n'`` an n x n matrix, ``'task'`` one per task axis of the human force,
#: ``'wrench'`` the 6 components of a wrench (the same for every robot). The
#: sizes above are the paper arm's; :func:`teleop_ndob_ros.config.resolve` checks a URDF rig
#: with :func:`robot_sizes`.
PER_JOINT: dict[str, dict[str, str]] = {
    'common': {'joints': 'n', 'master_joints': 'n'},
    'human_force': {f'force.{f}': 'task' for f in PROFILE_VECTORS},
    'master_sim': {'q0_rad': 'n', 'qd0_rad_s': 'n'},
    'slave_sim': {'q0_rad': 'n', 'qd0_rad_s': 'n', 'torque_limit_Nm': 'n',
                  'watchdog_damping_Nms_per_rad': 'n',
                  **{f'disturbance.{f}': 'n' for f in PROFILE_VECTORS},
                  **{f'ee_wrench.{f}': 'wrench' for f in PROFILE_VECTORS}},
    'ndob': {'L': 'n*n'},
    'ttc': {'p1': 'n*n', 'p2': 'n*n', 'torque_limit_Nm': 'n', 'position_lower_rad': 'n',
            'position_upper_rad': 'n', 'velocity_limit_rad_s': 'n'},
}


def robot_sizes(section: str, n: int, task: int | None) -> dict[str, int]:
    """``{dotted key: length}`` of :data:`PER_JOINT` for a robot of ``n`` joints and a human
    force of ``task`` components (None: leave those keys out), for :func:`from_flat`'s
    ``sizes``."""
    by_kind = {'n': n, 'n*n': n * n, 'task': task, 'wrench': 6}
    return {k: size for k, kind in PER_JOINT.get(section, {}).items()
            if (size := by_kind[kind]) is not None}


def free_sizes(section: str) -> dict[str, int | None]:
    """:data:`PER_JOINT` keys of ``section`` with no fixed length, for :func:`from_flat`: a
    node declares its parameters before it has loaded its robot, then checks the lengths
    against the robot with :func:`check_sizes`."""
    return {k: None for k in PER_JOINT.get(section, {})}


def check_sizes(section: str, obj: Any, n: int, where: str, *, task: int | None = None,
                joints: tuple[str, ...] = ()) -> None:
    """Every :data:`PER_JOINT` value of ``obj`` (the ``section`` dataclass) has the length a
    robot of ``n`` joints gives it (``task``: the human force's components, None: not
    checked).

    :raises ParamError: naming the first key whose length is wrong, and the robot's joints.
    """
    kinds = {'n': f'one per joint of {list(joints)}' if joints else 'one per joint',
             'n*n': f'{n}x{n}, row-major', 'task': 'one per human-force component',
             'wrench': '[Fx, Fy, Fz, Tx, Ty, Tz]'}
    for key, size in robot_sizes(section, n, task).items():
        value = _get_path(obj, key)
        if len(value) != size:
            raise ParamError(f'{where}{key}: expected {size} values '
                             f'({kinds[PER_JOINT[section][key]]}), got {len(value)}: '
                             f'{list(value)}')


NODE_PARAMS: dict[str, type] = {
    'human_force': HumanForceParams,
    'master_sim': MasterSimParams,
    'slave_sim': SlaveSimParams,
    'ndob': NdobParams,
    'ttc': TtcParams,
    'link': LinkParams,
}


@dataclass(frozen=True)
class RigParams:
    """The complete parameter set of one run."""

    common: CommonParams = field(default_factory=CommonParams)
    human_force: HumanForceParams = field(default_factory=HumanForceParams)
    master_sim: MasterSimParams = field(default_factory=MasterSimParams)
    slave_sim: SlaveSimParams = field(default_factory=SlaveSimParams)
    ndob: NdobParams = field(default_factory=NdobParams)
    ttc: TtcParams = field(default_factory=TtcParams)
    link: LinkParams = field(default_factory=LinkParams)

    def node(self, name: str) -> Any:
        return getattr(self, name)


# -- flattening ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldSpec:
    """One flattened parameter: ``name`` with dots, its Python type and its metadata."""

    name: str
    kind: type  # float, int, bool, str, or tuple (an array)
    item: type | None  # element type of an array
    default: Any
    description: str
    range: tuple[float, float] | None
    choices: tuple[str, ...] | None
    size: int | None
    live: bool


def _resolve(dc: type) -> dict[str, Any]:
    return typing.get_type_hints(dc)


def flat_fields(dc: type, prefix: str = '') -> list[FieldSpec]:
    """Every leaf field of dataclass ``dc``, nested dataclasses flattened with dots."""
    hints = _resolve(dc)
    out: list[FieldSpec] = []
    default_obj = dc()
    for f in dataclasses.fields(dc):
        tp = hints[f.name]
        value = getattr(default_obj, f.name)
        name = prefix + f.name
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            for sub in flat_fields(tp, name + '.'):
                out.append(dataclasses.replace(
                    sub, default=_get_path(value, sub.name[len(name) + 1:])))
            continue
        origin = typing.get_origin(tp)
        if origin is tuple:
            args = typing.get_args(tp)
            kind, item = tuple, args[0]
        else:
            kind, item = tp, None
        meta = f.metadata
        out.append(FieldSpec(name=name, kind=kind, item=item, default=value,
                             description=meta.get('description', ''),
                             range=meta.get('range'), choices=meta.get('choices'),
                             size=meta.get('size', len(value) if kind is tuple else None),
                             live=bool(meta.get('live', False))))
    return out


def _get_path(obj: Any, dotted: str) -> Any:
    for part in dotted.split('.'):
        obj = getattr(obj, part)
    return obj


def to_flat(obj: Any) -> dict[str, Any]:
    """A dataclass instance as ``{dotted name: value}`` (tuples become lists)."""
    out: dict[str, Any] = {}
    for spec in flat_fields(type(obj)):
        v = _get_path(obj, spec.name)
        out[spec.name] = list(v) if isinstance(v, tuple) else v
    return out


class ParamError(ValueError):
    """A parameter is unknown, of the wrong type, size or range. The message names the key,
    the value and what was expected."""


def check_value(spec: FieldSpec, value: Any, where: str = '') -> Any:
    """Validate and normalise one value for ``spec``; raise :class:`ParamError` if wrong."""
    key = f'{where}{spec.name}'

    def bad(expected: str) -> ParamError:
        return ParamError(f'{key}: expected {expected}, got {value!r}')

    def scalar(v: Any, tp: type) -> Any:
        if tp is float:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise bad('a number' if spec.kind is float else f'a list of {spec.size} numbers')
            v = float(v)
            if not math.isfinite(v):
                raise bad('a finite number')
        elif tp is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise bad('an integer')
        elif tp is bool:
            if not isinstance(v, bool):
                raise bad('true or false')
        elif tp is str and not isinstance(v, str):
            raise bad('a string')
        if spec.range is not None and tp in (float, int):
            lo, hi = spec.range
            if not lo <= v <= hi:
                raise bad(f'a value in [{lo}, {hi}]')
        return v

    if spec.kind is tuple:
        if not isinstance(value, list | tuple):
            raise bad(f'a list of {spec.size} values')
        if spec.size is not None and len(value) != spec.size:
            raise bad(f'{spec.size} values')
        assert spec.item is not None
        return tuple(scalar(v, spec.item) for v in value)
    v = scalar(value, spec.kind)
    if spec.choices is not None and v not in spec.choices:
        raise bad(f'one of {list(spec.choices)}')
    return v


def from_flat(dc: type, values: dict[str, Any], where: str = '',
              sizes: Mapping[str, int | None] | None = None) -> Any:
    """Build dataclass ``dc`` from ``{dotted name: value}``, defaults for missing keys.

    :param sizes: array lengths that replace the fields' own (a URDF robot's, see
        :func:`robot_sizes`; None: any length, see :func:`free_sizes`).
    :raises ParamError: for an unknown key or a bad value, naming it.
    """
    specs = {s.name: s for s in flat_fields(dc)}
    for key, size in (sizes or {}).items():
        if key in specs:
            specs[key] = dataclasses.replace(specs[key], size=size)
    for key in values:
        if key not in specs:
            raise ParamError(f'{where}{key}: unknown parameter; expected one of '
                             f'{sorted(specs)}')
    return _apply(dc(), {k: check_value(specs[k], v, where) for k, v in values.items()})


def apply_flat(obj: Any, flat: dict[str, Any]) -> Any:
    """``obj`` (a dataclass instance) with dotted ``flat`` values replaced (live updates)."""
    return _apply(obj, flat)


def _apply(obj: Any, flat: dict[str, Any]) -> Any:
    """``obj`` (a dataclass instance) with the dotted ``flat`` values replaced; nested
    dataclasses start from ``obj``'s own nested defaults."""
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            sub = {k[len(f.name) + 1:]: v for k, v in flat.items()
                   if k.startswith(f.name + '.')}
            if sub:
                changes[f.name] = _apply(value, sub)
        elif f.name in flat:
            changes[f.name] = flat[f.name]
    return dataclasses.replace(obj, **changes)
