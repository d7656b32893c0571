"""URDF arms through Pinocchio (core/urdf.py): the paper's arm as a URDF equals the analytic
model, real arms conserve energy and obey Remark 2, and a bad robot section fails before
anything runs, naming its key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from teleop_ndob_ros.config import ConfigError, load_rig, urdf_file
from teleop_ndob_ros.core.plant import SimulatedArm
from teleop_ndob_ros.core.robot import TwoLinkArm, TwoLinkParams
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.core.urdf import UrdfArm, UrdfError
from teleop_ndob_ros.params import RobotParams
from teleop_ndob_ros.scenario import default_gains, loop_setup, result_metrics, rig_models

pytest.importorskip('pinocchio')

PAPER_URDF = urdf_file(RobotParams(example='paper_two_link'))
PANDA_ARM = [f'panda_joint{i}' for i in range(1, 8)]


def _paper(payload_kg: float) -> tuple[UrdfArm, TwoLinkArm]:
    return (UrdfArm(PAPER_URDF, angles='absolute', task_axes='xy', payload_kg=payload_kg,
                    gravity_mps2=(0.0, 0.0, 0.0)),
            TwoLinkArm(TwoLinkParams(payload_kg=payload_kg)))


@pytest.mark.parametrize('payload_kg', [0.0, 30.0])
def test_paper_urdf_equals_two_link_arm(payload_kg: float) -> None:
    # Two independent statements of (37)-(44): Pinocchio on the URDF in absolute angles, and
    # the closed form.
    urdf, analytic = _paper(payload_kg)
    rng = np.random.default_rng(11)
    for _ in range(50):
        q, qd = rng.uniform(-4.0, 4.0, 2), rng.uniform(-3.0, 3.0, 2)
        tau = rng.uniform(-100.0, 100.0, 2)
        for name, args in (('mass_matrix', (q,)), ('coriolis', (q, qd)),
                           ('mdot_qd', (q, qd)), ('jacobian', (q,)),
                           ('forward_kinematics', (q,)), ('gravity', (q,)),
                           ('forward_dynamics', (q, qd, tau))):
            assert_allclose(getattr(urdf, name)(*args), getattr(analytic, name)(*args),
                            rtol=1e-12, atol=1e-12, err_msg=name)
    # μ by sampling can only over-estimate the true minimum, and not by much.
    mu = analytic.min_inertia_eigenvalue()
    assert mu <= urdf.min_inertia_eigenvalue() <= mu * 1.001


def test_paper_run_through_the_urdf_gives_the_paper_metrics() -> None:
    # The whole 60 s paper run, once with the analytic arms, once through the URDF.
    paper, urdf = load_rig(scenario='paper'), load_rig(scenario='paper_urdf')
    assert isinstance(rig_models(urdf)['slave_sim'], UrdfArm)
    a = result_metrics(paper, simulate_discrete(loop_setup(paper)), scenario='paper')
    b = result_metrics(urdf, simulate_discrete(loop_setup(urdf)), scenario='paper')
    for key in ('tracking_rms_rad', 'tracking_max_rad', 'tracking_norm_max_rad',
                'estimation_rms', 'estimation_max', 'estimation_norm_max'):
        assert_allclose(b[key], a[key], rtol=0.0, atol=1e-9, err_msg=key)
    assert b['bound_estimation'] == a['bound_estimation']


@pytest.mark.parametrize(('example', 'joints'), [('ur5', None), ('panda', PANDA_ARM)])
def test_energy_is_conserved_to_rk4_accuracy(example: str, joints: list[str] | None) -> None:
    # τ = d = 0, no friction, gravity on: kinetic + potential energy (Pinocchio's own
    # functions, independent of the ABA the plant integrates) stays constant up to RK4's
    # O(h⁴) error, which falls ~16x when the step halves.
    path = urdf_file(RobotParams(example=example))
    n = 6 if joints is None else len(joints)
    arm = UrdfArm(path, joints=joints, friction_Nms_per_rad=[0.0] * n)
    q0 = arm.sample_configurations(1, seed=4)[0]
    qd0 = np.random.default_rng(3).uniform(-1.0, 1.0, n)
    e0 = arm.kinetic_energy(q0, qd0) + arm.potential_energy(q0)
    drift = {}
    for h in (0.002, 0.001):
        plant = SimulatedArm(arm, q0, qd0)
        worst = 0.0
        for k in range(int(round(2.0 / h))):
            plant.step(k * h, np.zeros(n), h)
            worst = max(worst, abs(arm.kinetic_energy(plant.q, plant.qd)
                                   + arm.potential_energy(plant.q) - e0))
        drift[h] = worst
    assert abs(arm.potential_energy(plant.q) - arm.potential_energy(q0)) > 0.1  # it fell
    assert drift[0.001] < 1e-6 * abs(e0), drift
    assert drift[0.002] / drift[0.001] > 10.0, drift


def test_remark_2_ur5_in_gravity() -> None:
    # A constant joint disturbance on a UR5 with its 5 kg tool, master held still: the
    # estimate converges (e_d -> 0) and the tracking error falls to rounding; without the
    # observer the same load leaves a steady error.
    d = [0.0, 20.0, 10.0, 2.0, 0.0, 0.0]
    ov = {'human_force': {'force.kind': 'constant', 'force.offset': [0.0, 0.0, 0.0]},
          'slave_sim': {'disturbance.kind': 'constant', 'disturbance.offset': d},
          'common': {'duration_s': 4.0, 't_from_s': 3.0}}
    rig = load_rig(scenario='ur5_payload', overrides=ov)
    res = simulate_discrete(loop_setup(rig))
    assert_allclose(res.d[-1], d)
    assert np.max(np.abs(res.d[-1] - res.d_hat[-1])) < 1e-9
    assert np.max(np.abs(res.q[-1] - res.q_m[-1])) < 1e-9
    assert np.max(np.abs(res.d[0] - res.d_hat[0])) > 1.0  # it did have something to learn
    ov['common'] = {'duration_s': 1.0, 't_from_s': 0.5}
    off = load_rig(scenario='ur5_payload', overrides={**ov, 'ttc': {'use_observer': False}})
    res = simulate_discrete(loop_setup(off))
    assert np.max(np.abs(res.q[-1] - res.q_m[-1])) > 1e-3


def test_payload_adds_the_weight_of_a_point_mass() -> None:
    # Δg = -J_pᵀ m g for a point mass at the tool: Pinocchio's RNEA with the appended body
    # against its frame Jacobian.
    path = urdf_file(RobotParams(example='ur5'))
    bare = UrdfArm(path, ee_frame='tool0')
    loaded = UrdfArm(path, ee_frame='tool0', payload_kg=5.0)
    q = bare.sample_configurations(5, seed=1)
    for qi in q:
        expected = bare.gravity(qi) - bare.jacobian(qi).T @ (5.0 * bare.gravity_mps2)
        assert_allclose(loaded.gravity(qi), expected, rtol=1e-12, atol=1e-10)


def test_joint_order_and_locked_joints() -> None:
    path = urdf_file(RobotParams(example='panda'))
    arm = UrdfArm(path, joints=PANDA_ARM, locked={'panda_finger_joint1': 0.02,
                                                   'panda_finger_joint2': 0.02})
    rev = UrdfArm(path, joints=PANDA_ARM[::-1], locked={'panda_finger_joint1': 0.02,
                                                         'panda_finger_joint2': 0.02})
    assert arm.n == 7 and rev.joint_names == tuple(PANDA_ARM[::-1])
    q = arm.sample_configurations(1, seed=2)[0]
    qd = np.linspace(-0.5, 0.5, 7)
    assert_allclose(rev.mass_matrix(q[::-1]), arm.mass_matrix(q)[::-1, ::-1], atol=1e-12)
    assert_allclose(rev.bias(q[::-1], qd[::-1]), arm.bias(q, qd)[::-1], atol=1e-12)
    assert_allclose(rev.jacobian(q[::-1]), arm.jacobian(q)[:, ::-1], atol=1e-12)
    assert_allclose(rev.effort_limit, arm.effort_limit[::-1])
    # A batch evaluates member by member.
    qs = arm.sample_configurations(3, seed=5)
    assert_allclose(arm.mass_matrix(qs)[1], arm.mass_matrix(qs[1]))


def test_default_gains_have_the_paper_poles_on_every_joint() -> None:
    paper = np.linalg.eigvals(-np.array([[0.0, -1.0], [100.0, 10.0]]))
    for n in (6, 7):
        L, p1, p2 = default_gains(n)
        eig = np.linalg.eigvals(-L)
        pairs = n // 2
        expected = [*np.repeat(paper, pairs), *([-10.0] if n % 2 else [])]
        assert_allclose(np.sort_complex(eig), np.sort_complex(expected), atol=1e-9)
        assert_allclose(p1, 10.0 * np.eye(n))
        assert_allclose(p2, 10.0 * np.eye(n))


def _cfg(tmp_path: Path, slave: dict[str, object], **nodes: dict[str, object]) -> Path:
    sections = {'slave_sim': slave, **nodes}
    text = ''.join(f'/scenario/t/{name}:\n  ros__parameters: {json.dumps(values)}\n'
                   for name, values in sections.items())
    base = (Path(__file__).resolve().parent.parent / 'config' / 'teleop.yaml').read_text()
    p = tmp_path / 'cfg.yaml'
    p.write_text(base + '\n' + text)
    return p


UR5 = {'robot.example': 'ur5', 'disturbance.kind': 'constant',
       'disturbance.offset': [0.0] * 6}
FORCE = {'force.kind': 'constant', 'force.offset': [0.0, 0.0, 0.0]}


def test_a_ur5_section_resolves_with_the_robot_defaults(tmp_path: Path) -> None:
    rig = load_rig(_cfg(tmp_path, UR5, human_force=FORCE), scenario='t')
    assert rig.common.joints[0] == 'shoulder_pan_joint' and len(rig.ndob.L) == 36
    assert rig.slave_sim.torque_limit_Nm == (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
    assert rig.master_sim.robot.example == 'ur5' and rig.master_sim.robot.payload_kg == 0.0


@pytest.mark.parametrize(('slave', 'nodes', 'match'), [
    ({'robot.urdf': 'BROKEN'}, {}, r'slave_sim\.robot\.urdf: .*cannot load it as a URDF'),
    ({'robot.urdf': '/nonexistent/arm.urdf'}, {}, r'slave_sim\.robot\.urdf: .*no such URDF'),
    ({'robot.joints': ['shoulder_pan_joint', 'elbow_joynt']}, {},
     r"slave_sim\.robot\.joints: .*joint 'elbow_joynt' is not in the URDF"),
    ({'robot.example': 'panda', 'robot.joints': PANDA_ARM,
      'robot.locked_joints': ['panda_finger_joint1'], 'robot.locked_values': [0.5],
      'disturbance.offset': [0.0] * 7},
     {}, r'slave_sim\.robot\.locked_values: .*panda_finger_joint1.* = 0\.5: expected a value '
         r'within its limits \[0\.0, 0\.04\]'),
    ({}, {'master_sim': {'robot.ee_frame': 'hand'}},
     r"master_sim\.robot\.ee_frame: .*'hand' is not a frame of the model"),
    ({'torque_limit_Nm': [150.0, 150.0, 150.0, 28.0, 28.0, 50.0]}, {},
     r'slave_sim\.torque_limit_Nm = .*above the URDF effort limits .*wrist_3_joint: 50 > 28'),
    ({'q0_rad': [0.0, 0.0, 4.0, 0.0, 0.0, 0.0]}, {},
     r'slave_sim\.q0_rad = .*outside the URDF position limits: elbow_joint = 4'),
    ({'disturbance.offset': [1.0, 2.0]}, {},
     r'slave_sim\.disturbance\.offset: expected 6 values, got \[1\.0, 2\.0\]'),
])
def test_bad_robot_sections_fail_naming_the_key(tmp_path: Path, slave: dict[str, object],
                                               nodes: dict[str, dict[str, object]],
                                               match: str) -> None:
    broken = tmp_path / 'BROKEN'
    broken.write_text('<robot name="x"><link name="a"><joint></robot')
    values = {**UR5, **slave}
    if values.get('robot.urdf') == 'BROKEN':
        values['robot.urdf'] = str(broken)
    if 'robot.urdf' in values:
        values.pop('robot.example')
    nodes = {'human_force': FORCE, **nodes}
    with pytest.raises(ConfigError, match=match):
        load_rig(_cfg(tmp_path, values, **nodes), scenario='t')


def test_urdf_errors_carry_the_argument_at_fault() -> None:
    with pytest.raises(UrdfError, match=r"end-effector frame 'nope' is not a frame") as info:
        UrdfArm(PAPER_URDF, ee_frame='nope')
    assert info.value.key == 'ee_frame'
    with pytest.raises(UrdfError, match='parallel joint axes') as info:
        UrdfArm(urdf_file(RobotParams(example='ur5')), angles='absolute')
    assert info.value.key == 'angles'


def test_simulate_cli_runs_the_ur5_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    from teleop_ndob_ros.cli import main

    assert main(['simulate', '--scenario', 'ur5_payload', '--duration', '1.0',
                 '--t-from', '0.5', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out['tracking_rms_rad']) == 6
    assert out['estimation_norm_max'] is not None


#: Every URDF scenario but paper_urdf (the paper's own rig, checked against TwoLinkArm above):
#: (scenario, run length, the largest slave-to-master tool distance after the transient).
SENSIBLE = [('ur5_payload', 6.0, 5e-3), ('double_pendulum_gravity', 8.0, 1e-2),
            ('panda_contact', 6.0, 2.5e-2),  # 2 cm at the wall's onset, 0.2 mm after it
            ('so101_teleop', 6.0, 2e-2)]


def test_every_urdf_scenario_is_checked_for_sense() -> None:
    from teleop_ndob_ros.config import is_urdf, load_config, resolve

    cfg = load_config()
    urdf = {s for s in cfg.scenario_names() if is_urdf(resolve(cfg, s).slave_sim.robot)}
    assert urdf == {s for s, _, _ in SENSIBLE} | {'paper_urdf'}


@pytest.mark.parametrize(('scenario', 'duration_s', 'tool_error_m'), SENSIBLE)
def test_urdf_scenarios_are_physically_sensible(scenario: str, duration_s: float,
                                                tool_error_m: float) -> None:
    # Torques within the effort limits (the URDF's, or the config's where the URDF has none)
    # after the transient, joints and velocities within their limits, the slave's tool
    # within millimetres of the master's.
    rig = load_rig(scenario=scenario, overrides={'common': {'duration_s': duration_s,
                                                            't_from_s': 1.0}})
    res = simulate_discrete(loop_setup(rig))
    slave = rig_models(rig)['slave_sim']
    assert isinstance(slave, UrdfArm)
    limit = np.minimum(slave.effort_limit, rig.slave_sim.torque_limit_Nm)
    after = res.t >= 1.0
    assert np.all(np.abs(res.tau[after]) <= 0.8 * limit)
    theta = slave.joint_angles(res.q)
    assert np.all((theta >= slave.lower_limit) & (theta <= slave.upper_limit))
    assert np.all(np.abs(res.qd) <= slave.velocity_limit)
    tool_error = np.linalg.norm(slave.forward_kinematics(res.q[after])
                                - slave.forward_kinematics(res.q_m[after]), axis=-1)
    assert np.max(tool_error) < tool_error_m
    moved = np.ptp(slave.forward_kinematics(res.q_m), axis=0)
    assert np.max(moved) > 0.05  # the operator did move the leader


def test_component_products_for_n_joints_equal_the_loop() -> None:
    # The unrolled products (core/linalg.py) against a plain left-to-right sum, bit for bit,
    # for square and Jacobian shapes, one arm and a batch.
    from functools import reduce

    from teleop_ndob_ros.core.linalg import matvec_c, rmatvec_c, split, split_mat

    def dot(row: tuple[float, ...], v: tuple[float, ...]) -> float:
        return reduce(lambda acc, ax: acc + ax[0] * ax[1], zip(row[1:], v[1:]), row[0] * v[0])

    rng = np.random.default_rng(0)
    for rows, cols in ((3, 6), (6, 6), (7, 7), (2, 7), (9, 9)):
        A = rng.standard_normal((rows, cols))
        v, w = split(rng.standard_normal(cols)), split(rng.standard_normal(rows))
        assert matvec_c(split_mat(A), v) == tuple(dot(r, v) for r in split_mat(A))
        assert rmatvec_c(split_mat(A), w) == tuple(dot(r, w) for r in split_mat(A.T.copy()))
        Ab, vb = rng.standard_normal((3, rows, cols)), rng.standard_normal((3, cols))
        batch = np.stack(matvec_c(split_mat(Ab), split(vb)), axis=-1)
        for i in range(3):
            assert tuple(batch[i]) == matvec_c(split_mat(Ab[i]), split(vb[i]))


def test_a_locked_joint_is_the_full_model_held_at_its_value() -> None:
    # The SO-101 with its gripper locked at 0.3 rad (reduced model) against the full
    # 6-joint model at the same gripper angle, gripper at rest: the arm block of M, and the
    # bias, equal; robot.joints defaults to every joint that is not locked.
    path = urdf_file(RobotParams(example='so101'))
    arm = UrdfArm(path, locked={'gripper': 0.3})
    full = UrdfArm(path)
    assert arm.joint_names == full.joint_names[:5] and arm.ee_frame == full.ee_frame
    for q in arm.sample_configurations(5, seed=3):
        qf = np.append(q, 0.3)
        qd = np.linspace(-1.0, 1.0, 5)
        assert_allclose(arm.mass_matrix(q), full.mass_matrix(qf)[:5, :5], atol=1e-12)
        assert_allclose(arm.bias(q, qd), full.bias(qf, np.append(qd, 0.0))[:5], atol=1e-12)
        assert_allclose(arm.forward_kinematics(q), full.forward_kinematics(qf), atol=1e-12)
    with pytest.raises(UrdfError, match=r"locked joint 'gripper' = 3\.0: expected a value "
                                         r'within its limits') as info:
        UrdfArm(path, locked={'gripper': 3.0})
    assert info.value.key == 'locked_values'


def test_a_batch_of_urdf_members_equals_the_single_runs() -> None:
    # simulate_batch runs a URDF arm's members one by one (UrdfArm.loops_over_batch); each
    # member's metrics are those of its own simulate_discrete run.
    from teleop_ndob_ros.bench.harness import gain_grid_members
    from teleop_ndob_ros.core.batch import simulate_batch
    from teleop_ndob_ros.core.metrics import error_metrics

    rig = load_rig(scenario='ur5_payload', overrides={'common': {'duration_s': 0.3,
                                                                 't_from_s': 0.1}})
    members, _ = gain_grid_members(loop_setup(rig), [0.5, 1.0], [10.0, 20.0])
    batch = simulate_batch(members, t_from_s=0.1)
    assert batch.size == 4 and batch.valid.all() and batch.metrics['tracking_rms_rad'].shape \
        == (4, 6)
    for i, m in enumerate(members):
        r = simulate_discrete(m)
        want = error_metrics(r.t, r.q_m, r.q, r.d, r.d_hat, t_from_s=0.1)
        np.testing.assert_allclose(batch.metrics['tracking_rms_rad'][i],
                                   want['tracking_rms_rad'], rtol=1e-12, atol=0)


@pytest.mark.parametrize('n', [3, 6, 7])
def test_the_realtime_observer_discretisation_for_n_joints_equals_expm(n: int) -> None:
    # variable_h (realtime): (Φ, Γ) of an n x n L from its eigen-decomposition, by numpy's
    # products for n > 2, against scipy's expm of the augmented matrix (core.ndob.discretize)
    from teleop_ndob_ros.core.ndob import _SpectralDisc, discretize, spectral_form
    from teleop_ndob_ros.scenario import default_gains

    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    for L in (default_gains(n)[0], A @ A.T + n * np.eye(n) + 0.3 * rng.normal(size=(n, n))):
        disc = _SpectralDisc(spectral_form(L))
        for h in (1e-3, 1.37e-3, 0.02):
            Phi, Gam = disc(h)
            want_phi, want_gam = discretize(L, h)
            np.testing.assert_allclose(Phi, want_phi, rtol=0, atol=1e-13)
            np.testing.assert_allclose(Gam, want_gam, rtol=0, atol=1e-15)


def test_the_stacked_master_slave_step_equals_their_own_steps_bit_for_bit() -> None:
    # The offline loop moves a URDF master and slave over one period as one stacked RK4
    # (plant.step_pair_c); each arm must land exactly where its own step_c takes it, with the
    # master's first stage reused from acceleration_c, a ramped force and a held torque.
    from teleop_ndob_ros.core.plant import can_step_pair, step_pair_c

    s = loop_setup(load_rig(scenario='ur5_payload', overrides={'common': {
        'duration_s': 0.2, 't_from_s': 0.1}}))

    def arms() -> tuple[SimulatedArm, SimulatedArm]:
        return (SimulatedArm(s.master, s.q0_master, np.full(6, 0.3), input_kind='tip_force'),
                SimulatedArm(s.slave, s.q0_slave, np.linspace(-0.5, 0.5, 6),
                             disturbance=s.disturbance))

    (m1, s1), (m2, s2) = arms(), arms()
    assert can_step_pair(m1, s1)
    h = 1e-3
    rng = np.random.default_rng(4)
    force = tuple(rng.uniform(-20.0, 20.0, 3).tolist())
    for k in range(50):
        t = k * h
        force_next = tuple(rng.uniform(-20.0, 20.0, 3).tolist())
        tau = tuple(rng.uniform(-30.0, 30.0, 6).tolist())
        assert m1.acceleration_c(t, force) == m2.acceleration_c(t, force)
        step_pair_c(m1, s1, t, force, force_next, tau, h)
        m2.step_c(t, force, h, force_next)
        s2.step_c(t, tau, h)
        assert m1.xc == m2.xc and s1.xc == s2.xc, k
        force = force_next
    assert np.ptp(np.array(s1.xc)) > 0.1  # the arms moved
