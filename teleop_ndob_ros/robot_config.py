"""URDF robots in a config: a rig's robot sections resolved against their URDF.

:func:`with_robots` gives the master and the nominal models the slave's robot and every
per-joint value left at its two-joint default the robot's own (joint names, initial state,
limits, effort limits, n x n gains with the paper's poles: docs/robots.md);
:func:`robot_sizes_of` gives the per-joint array lengths a config must have. Every error is
a :class:`~teleop_ndob_ros.config_files.ConfigError` naming the key, before any node starts.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .config_files import ConfigError, is_urdf, urdf_file
from .params import (
    NODE_PARAMS,
    CommonParams,
    ParamError,
    RigParams,
    RobotParams,
    flat_fields,
    from_flat,
)

#: Nodes whose ``robot`` defaults to the slave's: the master (kinematically identical, as in
#: the paper and an SO-100 leader/follower pair) and the nominal models of NDOB and TTC.
ROBOT_NODES = ('slave_sim', 'master_sim', 'ndob', 'ttc')
#: Effort limits the URDF does not give are capped here (the torque-limit parameters' range).
MAX_TORQUE_LIMIT_NM = 1e6


def _robot_section(values: dict[str, Any], key: str, where: str) -> RobotParams:
    sub = {k[len('robot.'):]: v for k, v in values.items() if k.startswith('robot.')}
    try:
        robot: RobotParams = from_flat(RobotParams, sub, f'{key}.')
    except ParamError as exc:
        raise ConfigError(f'{where}: {exc}') from None
    return robot


def _load_robot(robot: RobotParams, key: str, where: str, *, gravity: bool = True) -> Any:
    from .core.urdf import UrdfError
    from .scenario import robot_model

    try:
        return robot_model(robot, urdf_file(robot, key), gravity=gravity)
    except UrdfError as exc:
        raise ConfigError(f'{where}: {key}.{exc.key}: {exc}') from None


def robot_sizes_of(merged: dict[str, dict[str, Any]], where: str) -> dict[str, dict[str, int]]:
    """The array lengths of the rig (``{section: {key: length}}``; the two-link arm's for the
    analytic arm). Values of :data:`~teleop_ndob_ros.params.PER_JOINT` keys that are still
    the two-joint defaults (the base file spells them out) are dropped from ``merged``, so
    :func:`with_robots` gives them the robot's values."""
    from .params import PER_JOINT, robot_sizes

    slave_robot = _robot_section(merged.get('slave_sim', {}), 'slave_sim.robot', where)
    if not is_urdf(slave_robot):  # the analytic two-link arm
        return {section: robot_sizes(section, 2, 2) for section in PER_JOINT}
    master_robot = _inherit(_robot_section(merged.get('master_sim', {}), 'master_sim.robot',
                                           where), slave_robot, keep_payload=True)
    slave = _load_robot(slave_robot, 'slave_sim.robot', where)
    master = _load_robot(master_robot, 'master_sim.robot', where)
    out = {}
    for section, keys in PER_JOINT.items():
        sizes = out[section] = robot_sizes(section, slave.n, master.task_dim)
        dc = CommonParams if section == 'common' else NODE_PARAMS[section]
        defaults = {f.name: f.default for f in flat_fields(dc) if f.name in keys}
        values = merged.get(section, {})
        for key, default in defaults.items():
            value = values.get(key)
            if (isinstance(value, list | tuple) and tuple(value) == tuple(default)
                    and len(value) != sizes[key]):
                del values[key]
    return out


def _inherit(own: RobotParams, slave: RobotParams, *, keep_payload: bool) -> RobotParams:
    # Keys left at their defaults take the slave's value; a master keeps its own payload.
    default = RobotParams()
    changes = {}
    for f in dataclasses.fields(RobotParams):
        if keep_payload and f.name.startswith('payload_'):
            continue
        if getattr(own, f.name) == getattr(default, f.name):
            changes[f.name] = getattr(slave, f.name)
    return dataclasses.replace(own, **changes)


def with_robots(rig: RigParams, where: str) -> RigParams:
    """``rig`` with its URDF robots resolved: the master and the nominal models inherit the
    slave's robot, and every per-joint value left at its two-joint default takes the robot's
    (joint names, initial state from the URDF's limits, effort limits as torque limits,
    n x n gains with the paper's poles; see docs/robots.md). Each robot is loaded once here,
    so a URDF that fails, a joint or frame that is not in it, or a locked value outside its
    limits is a :class:`ConfigError` naming the key before anything runs. An analytic rig is
    returned unchanged.
    """
    from .params import MasterSimParams, NdobParams, SlaveSimParams, TtcParams
    from .scenario import default_gains, has_wrench

    slave_robot = rig.slave_sim.robot
    wrench = rig.slave_sim.ee_wrench
    if wrench.kind == 'paper':
        raise ConfigError(f"{where}: slave_sim.ee_wrench.kind = 'paper': the paper has no "
                          'end-effector wrench; expected constant, step, sinusoid, chirp or '
                          'noise')
    if not is_urdf(slave_robot):
        if has_wrench(wrench):
            raise ConfigError(f'{where}: slave_sim.ee_wrench: set, but slave_sim.robot '
                              'selects no URDF; expected slave_sim.robot.urdf or .example (a '
                              "wrench acts through the end-effector frame's Jacobian)")
        for name in ROBOT_NODES[1:]:
            if rig.node(name).robot != RobotParams():
                raise ConfigError(f'{where}: {name}.robot.*: set, but slave_sim.robot selects '
                                  'no URDF; expected slave_sim.robot.urdf or .example first '
                                  '(the master and the nominal models follow the slave)')
        return rig
    defaults = {'master_sim': (MasterSimParams().arm, 'arm'),
                'slave_sim': (SlaveSimParams().arm, 'arm'),
                'ndob': (NdobParams().nominal, 'nominal'), 'ttc': (TtcParams().nominal,
                                                                   'nominal')}
    nodes: dict[str, Any] = {}
    models = {}
    for name in ROBOT_NODES:
        node = rig.node(name)
        default_arm, arm_key = defaults[name]
        if getattr(node, arm_key) != default_arm:
            raise ConfigError(f'{where}: {name}.{arm_key}.*: set, but the robot is a URDF '
                              f'({name}.robot); expected robot.* keys (robot.payload_kg for '
                              'the load)')
        robot = node.robot if name == 'slave_sim' else _inherit(
            node.robot, slave_robot, keep_payload=name == 'master_sim')
        models[name] = _load_robot(robot, f'{name}.robot', where, gravity=not (
            name == 'master_sim' and rig.master_sim.gravity_compensation))
        nodes[name] = dataclasses.replace(node, robot=robot)
    slave, master = models['slave_sim'], models['master_sim']
    n = slave.n
    for name in ROBOT_NODES[1:]:
        if models[name].n != n:
            raise ConfigError(f'{where}: {name}.robot: {models[name].n} controlled joints '
                              f'({list(models[name].joint_names)}); expected {n}, as '
                              f'slave_sim.robot ({list(slave.joint_names)})')

    def per_joint(value: tuple[Any, ...], two_joint_default: tuple[Any, ...], fill: Any,
                  key: str, *, from_urdf: bool = False) -> tuple[Any, ...]:
        # A two-joint default is the robot's value when the URDF has one (names, effort
        # limits), else only when it cannot apply (n != 2).
        if value == tuple(two_joint_default) and (from_urdf or n != 2):
            value = tuple(fill)
        size = n
        if len(value) != size:
            raise ConfigError(f'{where}: {key} = {list(value)}: expected {size} values, one '
                              f'per joint of {list(slave.joint_names)}')
        return value

    D = RigParams()
    common = dataclasses.replace(
        rig.common,
        joints=per_joint(rig.common.joints, D.common.joints, slave.joint_names,
                         '/**.joints', from_urdf=True),
        master_joints=per_joint(rig.common.master_joints, D.common.master_joints,
                                ['master_' + j for j in master.joint_names],
                                '/**.master_joints', from_urdf=True))
    home = home_state(slave)
    effort = tuple(float(min(e, MAX_TORQUE_LIMIT_NM)) for e in slave.effort_limit)
    m_task = master.task_dim
    L, p1, p2 = default_gains(n)
    for name, model in (('master_sim', master), ('slave_sim', slave)):
        node = nodes[name]
        q0 = per_joint(node.q0_rad, D.node(name).q0_rad, home, f'{name}.q0_rad')
        qd0 = per_joint(node.qd0_rad_s, D.node(name).qd0_rad_s, (0.0,) * n,
                        f'{name}.qd0_rad_s')
        theta = model.joint_angles(np_array(q0))
        outside = [(j, t, lo, hi) for j, t, lo, hi in zip(
            model.joint_names, theta, model.lower_limit, model.upper_limit)
            if not lo <= t <= hi]
        if outside:
            raise ConfigError(f'{where}: {name}.q0_rad = {list(q0)}: outside the URDF '
                              'position limits: ' + ', '.join(
                                  f'{j} = {t:.6g} not in [{lo:.6g}, {hi:.6g}]'
                                  for j, t, lo, hi in outside))
        changes: dict[str, Any] = {'q0_rad': q0, 'qd0_rad_s': qd0}
        if name == 'slave_sim':
            changes['torque_limit_Nm'] = per_joint(
                node.torque_limit_Nm, D.slave_sim.torque_limit_Nm, effort,
                'slave_sim.torque_limit_Nm', from_urdf=True)
            changes['watchdog_damping_Nms_per_rad'] = per_joint(
                node.watchdog_damping_Nms_per_rad, D.slave_sim.watchdog_damping_Nms_per_rad,
                watchdog_brake(model, q0, D.slave_sim.watchdog_damping_Nms_per_rad[0],
                       rig.common.rate_hz), 'slave_sim.watchdog_damping_Nms_per_rad',
                from_urdf=True)
            changes['disturbance'] = _profile_for(node.disturbance, n,
                                                  'slave_sim.disturbance', where)
        nodes[name] = dataclasses.replace(node, **changes)
    ttc_limit = per_joint(nodes['ttc'].torque_limit_Nm, D.ttc.torque_limit_Nm, effort,
                          'ttc.torque_limit_Nm', from_urdf=True)
    for key, limit in (('slave_sim.torque_limit_Nm', nodes['slave_sim'].torque_limit_Nm),
                       ('ttc.torque_limit_Nm', ttc_limit)):
        over = [(j, lim, e) for j, lim, e in zip(slave.joint_names, limit, effort) if lim > e]
        if over:
            raise ConfigError(f'{where}: {key} = {list(limit)}: above the URDF effort limits '
                              '(a config may tighten them, never loosen them): ' + ', '.join(
                                  f'{j}: {lim:g} > {e:g} N m' for j, lim, e in over))
    nodes['ttc'] = dataclasses.replace(nodes['ttc'], **_joint_limits(
        nodes['ttc'], slave, per_joint, where))
    nodes['ndob'] = dataclasses.replace(nodes['ndob'], L=_gain(rig.ndob.L, D.ndob.L, L, n))
    nodes['ttc'] = dataclasses.replace(
        nodes['ttc'], torque_limit_Nm=ttc_limit, p1=_gain(rig.ttc.p1, D.ttc.p1, p1, n),
        p2=_gain(rig.ttc.p2, D.ttc.p2, p2, n))
    force = _profile_for(rig.human_force.force, m_task, 'human_force.force', where)
    return dataclasses.replace(
        rig, common=common, human_force=dataclasses.replace(rig.human_force, force=force),
        master_sim=nodes['master_sim'], slave_sim=nodes['slave_sim'], ndob=nodes['ndob'],
        ttc=nodes['ttc'])


def _joint_limits(ttc: Any, slave: Any, per_joint: Any, where: str) -> dict[str, Any]:
    """``ttc.position_lower_rad``, ``position_upper_rad``, ``velocity_limit_rad_s`` from the
    slave's URDF (relative angles: q is the URDF's joint coordinate), each default replaced
    by the URDF's value; a value the config gives may tighten the URDF's, never loosen it."""
    from .core.limits import NO_LIMIT
    from .params import TtcParams

    D = TtcParams()
    urdf = slave.angles == 'relative'

    def clip(a: Any) -> tuple[float, ...]:
        return tuple(float(min(max(x, -NO_LIMIT), NO_LIMIT)) for x in a)

    out = {}
    for key, mine, sign in (('position_lower_rad', slave.lower_limit, -1.0),
                            ('position_upper_rad', slave.upper_limit, 1.0),
                            ('velocity_limit_rad_s', slave.velocity_limit, 1.0)):
        limit = clip(mine) if urdf else (sign * NO_LIMIT,) * slave.n
        value = per_joint(getattr(ttc, key), getattr(D, key), limit, f'ttc.{key}',
                          from_urdf=True)
        looser = [(j, v, u) for j, v, u in zip(slave.joint_names, value, limit)
                  if sign * v > sign * u]
        if looser:
            raise ConfigError(f'{where}: ttc.{key} = {list(value)}: looser than the URDF '
                              '(a config may tighten its limits, never loosen them): '
                              + ', '.join(f'{j}: {v:g} vs {u:g}' for j, v, u in looser))
        out[key] = value
    return out


#: The watchdog brake of a URDF joint stops it in this many periods (``b = I / (k h)``).
BRAKE_PERIODS = 10


def watchdog_brake(model: Any, q0: tuple[float, ...], cap: float, rate_hz: float
           ) -> tuple[float, ...]:
    """Watchdog damping per joint of a URDF arm: the paper's 50 N m s/rad where the joint is
    heavy enough, else ``rate / (BRAKE_PERIODS (M⁻¹(q0))_jj)``: a damping far above the joint's
    inertia over the period makes the held brake torque ``-b q̇_k`` an unstable sampled
    feedback (stable only for ``b h / I < 2``; measured: a UR5's wrist 3 under the 50 N m
    s/rad brake spun to 7 rad/s in a realtime run, and diverges in 13 periods offline)."""
    import numpy as np

    # 1 / (M⁻¹)_jj: the joint's inertia with the others free, the one the brake meets.
    inv = np.linalg.inv(model.mass_matrix(np_array(tuple(q0))))
    return tuple(float(min(cap, rate_hz / (BRAKE_PERIODS * inv[j, j])))
                 for j in range(model.n))


def np_array(values: tuple[float, ...]) -> Any:
    import numpy as np

    return np.array(values, dtype=float)


def home_state(model: Any) -> tuple[float, ...]:
    # 0 where the limits allow it, else the middle of the range.
    out = []
    for lo, hi in zip(model.lower_limit, model.upper_limit):
        out.append(0.0 if lo <= 0.0 <= hi else float((lo + hi) / 2))
    theta = np_array(tuple(out))
    return tuple(float(x) for x in model.q_from_joint_angles(theta))


def _gain(value: tuple[float, ...], paper: tuple[float, ...], default: Any,
          n: int) -> tuple[float, ...]:
    # The paper's 2x2 gain on an n-joint robot means "the paper's poles on every joint".
    if value == paper and n != 2:
        return tuple(float(x) for x in default.reshape(-1))
    return value


def _profile_for(p: Any, m: int, key: str, where: str) -> Any:
    """A profile's vectors at length ``m``: the two-component zero defaults become m zeros;
    every vector given must have m components."""
    if p.kind == 'paper':
        if m != 2:
            raise ConfigError(f"{where}: {key}.kind = 'paper': eqs. (45)/(47) have 2 "
                              f'components; this robot needs {m}: expected another kind '
                              '(constant, step, sinusoid, chirp, noise)')
        return p
    changes = {}
    for f in ('offset', 'amplitude', 'omega_rad_s', 'phase_rad', 'final', 'noise_sigma'):
        v = getattr(p, f)
        if v == (0.0, 0.0):
            v = (0.0,) * m
        if len(v) != m:
            raise ConfigError(f'{where}: {key}.{f} = {list(v)}: expected {m} values')
        changes[f] = v
    return dataclasses.replace(p, **changes)
