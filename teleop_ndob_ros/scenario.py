"""Parameters -> core objects: the one place that maps :mod:`params` onto :mod:`core`.

Nodes and the offline simulator both build their models, profiles and gains here, so they
cannot drift apart.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .core import profiles as pr
from .core.bilateral import FeedbackSetup
from .core.bounds import IssBounds, iss_bounds
from .core.human import CirclePath
from .core.limits import JointLimits
from .core.link import LinkSettings
from .core.metrics import error_metrics
from .core.momentum import resolve_estimates
from .core.prediction import MasterLinkSetup
from .core.robot import RobotModel, TwoLinkArm, TwoLinkParams
from .core.simulation import LoopSetup, SimResult
from .params import (
    PROFILE_KINDS,
    CommonParams,
    FeedbackParams,
    HumanForceParams,
    LinkParams,
    ParamError,
    ProfileParams,
    RigParams,
    RobotParams,
    check_sizes,
)

if TYPE_CHECKING:  # core.urdf imports Pinocchio on first use, not here
    from .core.urdf import UrdfArm


def build_profile(p: ProfileParams, *, role: str) -> pr.Profile:
    """A core profile from its parameters; ``role`` is ``'force'`` or ``'disturbance'``
    and picks eq. (45) or (47) for ``kind: paper``."""
    if p.kind == 'paper':
        return pr.PaperHumanForce() if role == 'force' else pr.PaperDisturbance()
    if p.kind == 'constant':
        return pr.Constant(np.array(p.offset))
    if p.kind == 'step':
        return pr.Step(np.array(p.offset), np.array(p.final), p.step_time_s, p.rise_time_s)
    if p.kind == 'sinusoid':
        return pr.Sinusoid(np.array(p.offset), np.array(p.amplitude), np.array(p.omega_rad_s),
                           np.array(p.phase_rad))
    if p.kind == 'chirp':
        return pr.Chirp(np.array(p.offset), np.array(p.amplitude), p.chirp_f0_hz,
                        p.chirp_f1_hz, p.chirp_duration_s)
    if p.kind == 'noise':
        return pr.BandLimitedNoise(np.array(p.offset), np.array(p.noise_sigma),
                                   p.noise_cutoff_hz, p.noise_components, p.seed)
    raise ValueError(f'profile kind {p.kind!r}: expected one of {list(PROFILE_KINDS)}')


def has_wrench(p: ProfileParams) -> bool:
    """True when an ``ee_wrench`` profile is more than the default zero constant."""
    return not (p.kind == 'constant' and not any(p.offset))


def build_disturbance(p: Any, model: RobotModel) -> pr.Profile:
    """The slave's disturbance from its ``slave_sim`` parameters ``p``: the joint profile,
    plus ``Jᵀ(q) ee_wrench`` when a wrench is set (``model`` then is the slave's URDF arm)."""
    joint = build_profile(p.disturbance, role='disturbance')
    if not has_wrench(p.ee_wrench):
        return joint
    jac = getattr(model, 'wrench_jacobian_c', None)
    if jac is None:
        raise ParamError('slave_sim.ee_wrench: set, but the slave is the analytic arm; '
                         'expected slave_sim.robot.urdf or .example (a wrench needs a frame '
                         'Jacobian)')
    return pr.WrenchDisturbance(joint, build_profile(p.ee_wrench, role='wrench'), jac)


def arm(p: TwoLinkParams) -> TwoLinkArm:
    return TwoLinkArm(p)


def robot_model(robot: RobotParams, path: Path, *, gravity: bool = True) -> UrdfArm:
    """A :class:`~teleop_ndob_ros.core.urdf.UrdfArm` from a resolved ``robot.*`` section and
    its file (:func:`teleop_ndob_ros.config.urdf_file`); ``gravity=False`` zeroes the gravity
    vector (a gravity-compensated master).

    :raises UrdfError: with ``key`` naming the ``robot.*`` key at fault.
    """
    from .core.urdf import UrdfArm, UrdfError

    if len(robot.locked_values) != len(robot.locked_joints):
        raise UrdfError(f'locked_values = {list(robot.locked_values)}: expected one value per '
                        f'locked joint {list(robot.locked_joints)}', 'locked_values')
    return UrdfArm(
        path, joints=robot.joints or None,
        locked=dict(zip(robot.locked_joints, robot.locked_values)),
        ee_frame=robot.ee_frame or None, payload_kg=robot.payload_kg,
        payload_frame=robot.payload_frame or None, payload_offset_m=robot.payload_offset_m,
        gravity_mps2=robot.gravity_mps2 if gravity else (0.0, 0.0, 0.0),
        friction_Nms_per_rad=robot.friction_Nms_per_rad or None, angles=robot.angles,
        task_axes=robot.task_axes)


#: The section of each node holding its analytic arm (``arm.*`` or ``nominal.*``).
ARM_KEYS = {'master_sim': 'arm', 'slave_sim': 'arm', 'ndob': 'nominal', 'ttc': 'nominal'}


def node_model(name: str, p: Any, common: CommonParams) -> RobotModel:
    """The robot of node ``name`` from its own resolved parameters ``p`` (the same rule as
    :func:`rig_models`: a URDF arm when ``p.robot`` selects one, the analytic arm of
    ``arm.*`` / ``nominal.*`` else), with every per-joint array of ``p`` and ``common``
    checked against its joints (:func:`~teleop_ndob_ros.params.check_sizes`): the nodes
    assume no number of joints.

    :raises ParamError: naming the key (a ``robot.*`` key for a URDF that fails to load, or
        an array of the wrong length).
    """
    from .config_files import ConfigError, is_urdf, urdf_file
    from .core.urdf import UrdfError

    where = f'{name}.'
    model: RobotModel
    if is_urdf(p.robot):
        gravity = not (name == 'master_sim' and p.gravity_compensation)
        try:
            model = robot_model(p.robot, urdf_file(p.robot, f'{name}.robot'), gravity=gravity)
        except UrdfError as exc:
            raise ParamError(f'{where}robot.{exc.key}: {exc}') from None
        except ConfigError as exc:
            raise ParamError(str(exc)) from None
        names = model.joint_names  # type: ignore[attr-defined]
    else:
        model = arm(getattr(p, ARM_KEYS[name]))
        names = ('joint1', 'joint2')
    check_sizes('common', common, model.n, where, joints=tuple(names))
    check_sizes(name, p, model.n, where, joints=tuple(
        common.master_joints if name == 'master_sim' else common.joints))
    return model


def task_dim(model: RobotModel) -> int:
    """Components of the human force the master takes (rows of its Jacobian)."""
    return int(np.asarray(model.jacobian(np.zeros(model.n))).shape[-2])


#: The paper's observer gain (46) in normal form: ``-L`` has the same poles, -5 ± 8.66i
#: (|λ| = 10), and ``‖e^{-Lt}‖ = e^{-5t}``, so one joint's disturbance rate does not leak
#: amplified into its partner's estimate (the paper's form turns 10 N m/s into 10 N m).
PAPER_POLE_BLOCK = np.array([[5.0, 5.0 * math.sqrt(3.0)], [-5.0 * math.sqrt(3.0), 5.0]])


def default_gains(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(L, p1, p2)`` for ``n`` joints with the paper's poles: ``L`` block-diagonal with
    :data:`PAPER_POLE_BLOCK` on joint pairs (1, 2), (3, 4), ... and, for odd ``n``, 10 on the
    last joint (a real pole at the pair's natural frequency); ``p1 = p2 = 10 I``, the error
    system ``s² + 10 s + 10`` on every joint (22)."""
    L = np.zeros((n, n))
    for i in range(0, n - 1, 2):
        L[i:i + 2, i:i + 2] = PAPER_POLE_BLOCK
    if n % 2:
        L[n - 1, n - 1] = 10.0
    return L, 10.0 * np.eye(n), 10.0 * np.eye(n)


def rig_models(rig: RigParams) -> dict[str, RobotModel]:
    """The robot of each node (``master_sim``, ``slave_sim``, ``ndob``, ``ttc``): the URDF
    arms of a resolved rig (:func:`teleop_ndob_ros.robot_config.with_robots`), else the analytic
    two-link arms. Equal robot sections share one model (its per-sample cache then serves
    both the observer and the controller)."""
    from .config_files import is_urdf, urdf_file

    if not is_urdf(rig.slave_sim.robot):
        return {'master_sim': arm(rig.master_sim.arm), 'slave_sim': arm(rig.slave_sim.arm),
                'ndob': arm(rig.ndob.nominal), 'ttc': arm(rig.ttc.nominal)}
    built: dict[tuple[RobotParams, bool], RobotModel] = {}
    out: dict[str, RobotModel] = {}
    for name in ('master_sim', 'slave_sim', 'ndob', 'ttc'):
        robot = rig.node(name).robot
        gravity = not (name == 'master_sim' and rig.master_sim.gravity_compensation)
        key = (robot, gravity)
        if key not in built:
            built[key] = robot_model(robot, urdf_file(robot, f'{name}.robot'), gravity=gravity)
        out[name] = built[key]
    return out


def matrix(flat: tuple[float, ...]) -> np.ndarray:
    """A flat row-major parameter as a square matrix."""
    n = int(round(len(flat) ** 0.5))
    return np.array(flat, dtype=float).reshape(n, n)


def loop_setup(rig: RigParams, *, delay_steps: int = 0) -> LoopSetup:
    """The offline loop for a resolved parameter set."""
    c = rig.common
    models = rig_models(rig)
    return LoopSetup(
        master=models['master_sim'], slave=models['slave_sim'],
        ndob_model=models['ndob'], ttc_model=models['ttc'],
        L=matrix(rig.ndob.L), p1=matrix(rig.ttc.p1), p2=matrix(rig.ttc.p2),
        human_force=build_profile(rig.human_force.force, role='force'),
        disturbance=build_disturbance(rig.slave_sim, models['slave_sim']),
        q0_master=np.array(rig.master_sim.q0_rad), qd0_master=np.array(rig.master_sim.qd0_rad_s),
        q0_slave=np.array(rig.slave_sim.q0_rad), qd0_slave=np.array(rig.slave_sim.qd0_rad_s),
        rate_hz=c.rate_hz, duration_s=c.duration_s, use_observer=rig.ttc.use_observer,
        substeps_master=rig.master_sim.substeps, substeps_slave=rig.slave_sim.substeps,
        slave_torque_limit_Nm=np.array(rig.slave_sim.torque_limit_Nm),
        ttc_torque_limit_Nm=np.array(rig.ttc.torque_limit_Nm),
        delay_steps=delay_steps, max_state_norm=rig.ttc.max_state_norm,
        slave_limits=joint_limits(rig.ttc, rig.common.joints),
        master_link=master_link_setup(rig), feedback=feedback_setup(rig),
        **observer_settings(rig))


def feedback_setup(rig: RigParams) -> FeedbackSetup | None:
    """The force feedback of ``master_sim.feedback`` with the operator of
    ``human_force.hand`` (None: unilateral, the paper's loop)."""
    fb = rig.master_sim.feedback
    if not fb.enabled:
        return None
    link, seed = feedback_link(fb, rig.link)
    return FeedbackSetup(gain=fb.gain, delay_steps=fb.delay_steps, tdpa=fb.tdpa,
                         space=fb.space, human=rig.human_force.hand, link=link,
                         link_seed=seed, intended=intended_circle(rig.human_force))


def intended_circle(hp: HumanForceParams) -> CirclePath | None:
    """The operator's task-space intended path of ``human_force.intended_path`` (None: the
    master's own path under the force, :func:`~.core.human.reference_path`)."""
    if hp.intended_path != 'circle':
        return None
    return CirclePath(radius_m=hp.circle.radius_m, period_s=hp.circle.period_s)


def feedback_link(fb: FeedbackParams, link: LinkParams) -> tuple[LinkSettings | None, int]:
    """The slave→master path of ``d̂``: ``(settings, seed)`` of the link when the rig has
    one and ``fb.over_link`` (the master→slave settings, the seed ``link.seed + 1`` so the
    two directions draw independently); ``(None, 0)``: the loopback delay line.

    :raises ParamError: ``fb.delay_steps`` set as well (two delays for one path).
    """
    if not (link.enabled and fb.over_link):
        return None, 0
    if fb.delay_steps:
        raise ParamError(f'master_sim.feedback.delay_steps = {fb.delay_steps}: d_hat returns '
                         'over the link (link.enabled, feedback.over_link), which sets its '
                         'delay; expected 0, or feedback.over_link false (--feedback-loopback) '
                         'for the loopback')
    return link_settings(link), link.seed + 1


def observer_settings(rig: RigParams) -> dict[str, Any]:
    """The ``ndob`` node's observer choice as :class:`LoopSetup` fields (the same
    resolution of ``''`` as the node: :func:`~.core.momentum.resolve_estimates`)."""
    p = rig.ndob
    used, felt = resolve_estimates(p.observer, p.estimate_used, p.feedback_estimate)
    return {'observer': p.observer, 'estimate_used': used, 'estimate_felt': felt,
            'momentum_gain': p.momentum_gain}


def joint_limits(ttc: Any, joints: tuple[str, ...]) -> JointLimits | None:
    """The slave's joint limits from the ``ttc`` parameters (None: no joint has one)."""
    return JointLimits.of(joints, ttc.position_lower_rad, ttc.position_upper_rad,
                          ttc.velocity_limit_rad_s)


def link_settings(p: LinkParams) -> LinkSettings:
    """The core link settings of the ``link`` parameters (ms -> s, % -> probability)."""
    return LinkSettings(
        delay_s=p.delay_ms / 1e3, jitter_s=p.jitter_ms / 1e3, jitter=p.jitter,
        loss_model=p.loss_model, loss_prob=p.loss_pct / 100.0, ge_p_good_bad=p.ge_p_good_bad,
        ge_p_bad_good=p.ge_p_bad_good, ge_loss_good=p.ge_loss_good,
        ge_loss_bad=p.ge_loss_bad, in_order=p.in_order,
        bandwidth_bps=p.bandwidth_kbps * 1e3, packet_bytes=p.packet_bytes)


def master_link_setup(rig: RigParams) -> MasterLinkSetup | None:
    """The offline twin of the ``link`` node and the ttc's link input (None: no link)."""
    if not rig.link.enabled:
        return None
    lp = rig.ttc.link
    return MasterLinkSetup(link_settings(rig.link), rig.link.seed,
                           prediction=lp.master_prediction, timeout_s=lp.master_timeout_s,
                           blend_s=lp.master_blend_s)


def bounds_for(rig: RigParams) -> IssBounds:
    """(19) and (36) for the run's gains, the true slave's μ and the disturbance's sup|ḋ|
    over the run."""
    slave = rig_models(rig)['slave_sim']
    dist = build_disturbance(rig.slave_sim, slave)
    T = rig.common.duration_s
    if isinstance(dist, pr.WrenchDisturbance):
        # d = d_joint + Jᵀ w: |ḋ| <= |ḋ_joint| + max‖J‖ |ẇ| + |J̇ᵀ w|; the last term needs
        # the motion and is left out (an estimate, as the sampled max‖J‖ is).
        sup = (pr.sup_norm(dist.joint, 0.0, T)
               + slave.max_wrench_jacobian_norm()  # type: ignore[attr-defined]
               * pr.sup_norm(dist.wrench, 0.0, T))
    else:
        sup = pr.sup_norm(dist, 0.0, T)
    return iss_bounds(matrix(rig.ndob.L), matrix(rig.ttc.p1), matrix(rig.ttc.p2),
                      mu=slave.min_inertia_eigenvalue(), sup_d_dot=sup)


def metrics_object(rig: RigParams, *, scenario: str, t: np.ndarray, q_m: np.ndarray,
                   q: np.ndarray, d: np.ndarray | None, d_hat: np.ndarray,
                   t_from_s: float | None = None,
                   bounds: IssBounds | None = None, extra: dict[str, Any] | None = None
                   ) -> dict[str, Any]:
    """The metrics object every command shares (``simulate``, ``run``, ``metrics BAG``).

    ``t`` is scenario time (s, sample 0 at 0). Bounds are on the error norms; ``within_bounds``
    compares the measured max norms after ``t_from_s`` with them.
    """
    t_from = rig.common.t_from_s if t_from_s is None else t_from_s
    b = bounds if bounds is not None else bounds_for(rig)
    m: dict[str, Any] = error_metrics(t, q_m, q, d, d_hat, t_from_s=t_from)
    out: dict[str, Any] = {
        'scenario': scenario,
        'ndob': bool(rig.ttc.use_observer),
        'rate_hz': rig.common.rate_hz,
        'duration_s': rig.common.duration_s,
        't_from_s': t_from,
        **m,
        'bound_tracking_rad': _finite_or_none(b.tracking_bound_rad),
        'bound_estimation': _finite_or_none(b.estimation_bound),
    }
    out['within_bounds'] = {
        'estimation': (None if out['bound_estimation'] is None
                       or m['estimation_norm_max'] is None
                       else bool(m['estimation_norm_max'] <= b.estimation_bound)),
        # (36) assumes the observer's estimate is cancelled.
        'tracking': (None if out['bound_tracking_rad'] is None or not rig.ttc.use_observer
                     else bool(m['tracking_norm_max_rad'] <= b.tracking_bound_rad)),
    }
    if extra:
        out.update(extra)
    return out


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def result_metrics(rig: RigParams, res: SimResult, *, scenario: str,
                   t_from_s: float | None = None, bounds: IssBounds | None = None
                   ) -> dict[str, Any]:
    """:func:`metrics_object` of an offline result."""
    return metrics_object(rig, scenario=scenario, t=res.t, q_m=res.q_m, q=res.q, d=res.d,
                          d_hat=res.d_hat, t_from_s=t_from_s, bounds=bounds)
