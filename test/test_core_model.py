"""The arm model (37)-(44), the RK4 plant integrator and the time profiles (45), (47).

Each property is checked against an independent computation: finite differences of the
model's own functions, the paper's printed formulas, ``solve_ivp``, or an FFT.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from _core_helpers import PAYLOAD_KG, Q0, master_arm, slave_arm
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from teleop_ndob_ros.core import (
    BandLimitedNoise,
    Chirp,
    Constant,
    PaperDisturbance,
    PaperHumanForce,
    RobotModel,
    SimulatedArm,
    Sinusoid,
    Step,
    TwoLinkArm,
    TwoLinkParams,
    joint_torque_from_tip_force,
)
from teleop_ndob_ros.core.integrators import rk4_step

RNG_SEED = 20240611

# The paper's two arms and one with every optional term and unequal links, so that no
# property holds only because of a coincidence of the paper's numbers.
ARMS = {
    'master': master_arm,
    'slave': slave_arm,
    'general': lambda: TwoLinkArm(TwoLinkParams(
        l1_m=0.5, l2_m=0.8, m1_kg=3.0, m2_kg=1.5, J1_kgm2=0.07, J2_kgm2=0.09, payload_kg=4.0,
        friction_Nms_per_rad=(0.3, 0.7), gravity_mps2=9.81)),
}


@pytest.fixture(params=list(ARMS))
def arm(request: pytest.FixtureRequest) -> TwoLinkArm:
    return ARMS[request.param]()


def random_states(count: int = 50) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(RNG_SEED)
    return rng.uniform(-2 * np.pi, 2 * np.pi, (count, 2)), rng.uniform(-3.0, 3.0, (count, 2))


def dM_dq(model: RobotModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``∂M/∂q_k`` by central differences, shape ``(n, n, n)`` indexed ``[k, i, j]``."""
    out = []
    for k in range(q.size):
        dq = np.zeros_like(q)
        dq[k] = h
        out.append((model.mass_matrix(q + dq) - model.mass_matrix(q - dq)) / (2 * h))
    return np.array(out)


# Central differences of M, whose entries are h cos(Δ) with h <= ~12 kg m²: truncation
# h_fd² |M'''| / 6 ~ 2e-12, round-off eps |M| / h_fd ~ 3e-9. 1e-7 (absolute, N m) covers both
# with margin and is still ~1e-7 of the terms compared.
FD_ATOL = 1e-7


# -- the model ----------------------------------------------------------------------------
def test_mass_matrix_is_symmetric_positive_definite(arm: TwoLinkArm) -> None:
    q, _ = random_states(200)
    M = arm.mass_matrix(q)  # a batch: also checks the (..., n) convention
    assert M.shape == (200, 2, 2)
    assert_allclose(M, np.swapaxes(M, -1, -2), rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(M) > 0.0)
    for qi, Mi in zip(q[:5], M[:5]):
        assert_allclose(arm.mass_matrix(qi), Mi, rtol=0, atol=0)


def test_mass_matrix_and_coriolis_match_the_printed_equations() -> None:
    # (38)-(43) transcribed as printed, with the parameters of Section VI (J = m l²/12).
    l1 = l2 = 0.6
    m1 = m2 = 2.0
    J1 = J2 = m1 * l1**2 / 12
    assert math.isclose(J1, 0.06, rel_tol=1e-12)
    q, qd = random_states()
    for payload, arm in ((0.0, master_arm()), (PAYLOAD_KG, slave_arm())):
        m = payload
        for (q1, q2), (qd1, qd2) in zip(q, qd):
            c, s = math.cos(q2 - q1), math.sin(q2 - q1)
            M = np.array([
                [J1 + m1 * l1**2 / 4 + m2 * l1**2 + m * l1**2,
                 (m2 * l1 * l2 / 2 + m * l1 * l2) * c],
                [(m2 * l1 * l2 / 2 + m * l1 * l2) * c, J2 + m2 * l2**2 / 4 + m * l2**2]])
            C = np.array([-(m2 / 2 + m) * l1 * l2 * qd2**2 * s,
                          (m2 / 2 + m) * l1 * l2 * qd1**2 * s])
            # Two float evaluations of the same expression: a few ulps of ~12.
            assert_allclose(arm.mass_matrix([q1, q2]), M, rtol=1e-13, atol=1e-13)
            assert_allclose(arm.coriolis([q1, q2], [qd1, qd2]), C, rtol=1e-13, atol=1e-12)


def link_point_jacobians(arm: TwoLinkArm, q: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """``(mass, ∂p/∂q)`` of the two centres of mass and the payload, from the geometry of
    Fig. 3 in absolute angles: independent of the model's formulas."""
    p = arm.params
    u1 = np.array([-math.sin(q[0]), math.cos(q[0])])  # ∂/∂q1 of [cos q1, sin q1]
    u2 = np.array([-math.sin(q[1]), math.cos(q[1])])
    z = np.zeros(2)
    return [(p.m1_kg, np.stack((p.l1_m / 2 * u1, z), axis=-1)),
            (p.m2_kg, np.stack((p.l1_m * u1, p.l2_m / 2 * u2), axis=-1)),
            (p.payload_kg, np.stack((p.l1_m * u1, p.l2_m * u2), axis=-1))]


def test_mass_matrix_is_the_kinetic_energy_of_the_links(arm: TwoLinkArm) -> None:
    # T = ½ q̇ᵀ M q̇ = ½ Σ m_i |v_i|² + ½ (J1 q̇1² + J2 q̇2²): each link turns at q̇_i
    # (absolute angles), so M = Σ m_i J_iᵀ J_i + diag(J1, J2).
    q, _ = random_states()
    for qi in q:
        M = np.diag([arm.params.J1_kgm2, arm.params.J2_kgm2])
        for mass, Jp in link_point_jacobians(arm, qi):
            M = M + mass * Jp.T @ Jp
        assert_allclose(arm.mass_matrix(qi), M, rtol=1e-13, atol=1e-13)
        # The payload sits at the end-effector: its Jacobian is the model's (44).
        assert_allclose(link_point_jacobians(arm, qi)[2][1], arm.jacobian(qi), atol=1e-15)


def test_gravity_is_the_gradient_of_the_potential_energy() -> None:
    arm = ARMS['general']()
    p = arm.params

    def potential(q: np.ndarray) -> float:  # heights of the masses; gravity along -y
        y_c1 = p.l1_m / 2 * math.sin(q[0])
        y_c2 = p.l1_m * math.sin(q[0]) + p.l2_m / 2 * math.sin(q[1])
        y_tip = float(arm.forward_kinematics(q)[1])
        return p.gravity_mps2 * (p.m1_kg * y_c1 + p.m2_kg * y_c2 + p.payload_kg * y_tip)

    h = 1e-6
    for qi in random_states()[0]:
        grad = [(potential(qi + h * e) - potential(qi - h * e)) / (2 * h) for e in np.eye(2)]
        # |V| ~ 1e2 J: round-off eps |V| / h ~ 2e-8, truncation ~h² |V'''| ~ 1e-10.
        assert_allclose(arm.gravity(qi), grad, rtol=0, atol=1e-6)


def test_tip_force_does_the_work_of_its_joint_torque() -> None:
    # Virtual work: τ = Jᵀ F makes τᵀ q̇ = Fᵀ ẋ, with ẋ from finite differences of the
    # forward kinematics along q̇ (so a missing transpose fails).
    arm = master_arm()
    rng = np.random.default_rng(RNG_SEED + 2)
    h = 1e-6
    for qi, qdi in zip(*random_states()):
        force = rng.uniform(-5.0, 5.0, 2)
        tau = joint_torque_from_tip_force(arm, qi, force)
        xdot = (arm.forward_kinematics(qi + h * qdi)
                - arm.forward_kinematics(qi - h * qdi)) / (2 * h)
        # |F| |ẋ| ~ 10: round-off ~eps / h x 10 ~ 2e-9.
        assert float(tau @ qdi) == pytest.approx(float(force @ xdot), abs=1e-7)


def test_mdot_qd_equals_time_derivative_of_M_along_a_motion(arm: TwoLinkArm) -> None:
    # Along q(t) = q + t q̇: d/dt M(q(t)) at t = 0, by central differences, times q̇.
    q, qd = random_states()
    h = 1e-6
    for qi, qdi in zip(q, qd):
        Mdot = (arm.mass_matrix(qi + h * qdi) - arm.mass_matrix(qi - h * qdi)) / (2 * h)
        assert_allclose(arm.mdot_qd(qi, qdi), Mdot @ qdi, rtol=0, atol=FD_ATOL * 10)
        # The same from the partials: Σ_k ∂M/∂q_k q̇_k q̇.
        dM = dM_dq(arm, qi)
        assert_allclose(arm.mdot_qd(qi, qdi), np.einsum('kij,k,j->i', dM, qdi, qdi),
                        rtol=0, atol=FD_ATOL * 10)
    assert_allclose(arm.mdot_qd(q, qd), np.array([arm.mdot_qd(a, b) for a, b in zip(q, qd)]),
                    rtol=0, atol=0)


def christoffel_coriolis_matrix(model: RobotModel, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """``C_mat[i, j] = Σ_k Γ_ijk q̇_k`` with ``Γ_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j - ∂M_jk/∂q_i)``
    from finite-difference partials of M: the textbook Coriolis matrix, independent of the
    model's own ``coriolis``."""
    dM = dM_dq(model, q)  # [k, i, j] = ∂M_ij/∂q_k
    gamma = 0.5 * (np.einsum('kij->ijk', dM) + np.einsum('jik->ijk', dM)
                   - np.einsum('ijk->ijk', dM))
    return np.einsum('ijk,k->ij', gamma, qd)


def test_coriolis_equals_christoffel_symbols(arm: TwoLinkArm) -> None:
    q, qd = random_states()
    for qi, qdi in zip(q, qd):
        Cm = christoffel_coriolis_matrix(arm, qi, qdi)
        assert_allclose(arm.coriolis(qi, qdi), Cm @ qdi, rtol=0, atol=FD_ATOL * 10)
        # Ṁ - 2 C_mat is skew-symmetric for the Christoffel C_mat (the passivity property).
        Mdot = np.einsum('kij,k->ij', dM_dq(arm, qi), qdi)
        S = Mdot - 2 * Cm
        assert_allclose(S, -S.T, rtol=0, atol=FD_ATOL * 10)


def test_energy_identity_qd_mdot_qd_equals_twice_qd_c(arm: TwoLinkArm) -> None:
    # C(q, q̇) = C_mat q̇ with Ṁ - 2 C_mat skew gives q̇ᵀ Ṁ q̇ = 2 q̇ᵀ C: the Coriolis force
    # does no work beyond the change of inertia, so ½ q̇ᵀ M q̇ is conserved when τ = 0.
    q, qd = random_states(500)
    lhs = np.einsum('bi,bi->b', qd, arm.mdot_qd(q, qd))
    rhs = 2 * np.einsum('bi,bi->b', qd, arm.coriolis(q, qd))
    scale = np.einsum('bi,bi->b', qd, qd) * np.abs(arm.mass_matrix(q)).max()
    assert_allclose(lhs, rhs, rtol=0, atol=1e-12 * scale.max())


def test_jacobian_equals_finite_differences_of_forward_kinematics(arm: TwoLinkArm) -> None:
    # Checks the corrected (44): the printed (2,2) entry l2 q sin q2 fails this.
    q, _ = random_states()
    h = 1e-6
    for qi in q:
        cols = []
        for k in range(2):
            dq = np.zeros(2)
            dq[k] = h
            cols.append((arm.forward_kinematics(qi + dq) - arm.forward_kinematics(qi - dq))
                        / (2 * h))
        # |x| <= l1 + l2 <= 1.3 m: truncation ~h² / 6, round-off ~eps / h ~ 2e-10.
        assert_allclose(arm.jacobian(qi), np.stack(cols, axis=-1), rtol=0, atol=1e-8)


def test_forward_kinematics_uses_absolute_angles() -> None:
    # docs/equations.md: q = [0, π/2] puts the upper arm along x and the forearm along y.
    assert_allclose(master_arm().forward_kinematics(Q0), [0.6, 0.6], atol=1e-15)
    assert_allclose(master_arm().forward_kinematics([0.3, 0.3]),
                    1.2 * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-15)


def test_forward_dynamics_inverts_the_equation_of_motion(arm: TwoLinkArm) -> None:
    q, qd = random_states()
    tau = np.random.default_rng(RNG_SEED + 1).uniform(-50.0, 50.0, q.shape)
    qdd = arm.forward_dynamics(q, qd, tau)
    lhs = np.einsum('bij,bj->bi', arm.mass_matrix(q), qdd) + arm.bias(q, qd)
    # An O(1)-conditioned 2x2 solve of values <= ~1e3: a few ulps of 1e3.
    assert_allclose(lhs, tau, rtol=0, atol=1e-10)
    # bias is the sum (7) of its three parts.
    assert_allclose(arm.bias(q, qd),
                    arm.coriolis(q, qd) + arm.friction(q, qd) + arm.gravity(q),
                    rtol=0, atol=1e-12)


def test_slave_inertia_determinant_matches_notes() -> None:
    # docs/equations.md:
    # with the 30 kg payload det M is about 130 at q = [0, π/2] and drops to about 5
    # where cos(q2 - q1) = ±1. The note rounds to those figures, so that is the tolerance.
    slave = slave_arm()
    assert np.linalg.det(slave.mass_matrix(Q0)) == pytest.approx(130.0, abs=5.0)
    for q in ([0.0, 0.0], [0.3, 0.3 + math.pi], [1.0, 1.0 - math.pi]):
        assert np.linalg.det(slave.mass_matrix(q)) == pytest.approx(5.0, abs=0.5)


def test_min_inertia_eigenvalue_equals_dense_sampling(arm: TwoLinkArm) -> None:
    mu = arm.min_inertia_eigenvalue()
    # M depends on q only through q2 - q1; a 721 x 721 grid on [-π, π]² (0.5° steps) contains
    # q2 - q1 = 0 and ±π exactly, where the minimum is, so the sampled min equals μ to
    # round-off; everywhere else λ_min is larger.
    g = np.linspace(-math.pi, math.pi, 721)
    q = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    lam = np.linalg.eigvalsh(arm.mass_matrix(q))[:, 0]
    assert lam.min() == pytest.approx(mu, rel=1e-12, abs=1e-13)
    qr, _ = random_states(2000)
    assert np.all(np.linalg.eigvalsh(arm.mass_matrix(qr * 10))[:, 0] >= mu - 1e-13)


# -- energy balance and the integrator ----------------------------------------------------
class FlippedCoriolisArm(TwoLinkArm):
    """The paper's arm with the sign of C reversed: a deliberately wrong model."""

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return -super().coriolis(q, qd)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return self.coriolis(q, qd)

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self.mass_matrix(q), (tau - self.bias(q, qd))[..., None])[..., 0]


def kinetic_energy(model: RobotModel, q: np.ndarray, qd: np.ndarray) -> float:
    return float(0.5 * qd @ model.mass_matrix(q) @ qd)


def energy_drift(model: RobotModel, h: float, duration_s: float = 3.0) -> float:
    """``max_t |E(t) - E(0)| / E(0)`` of a free (τ = d = 0) frictionless motion that passes
    through ``cos(q2 - q1) = ±1``, where the slave's inertia is nearly singular."""
    q0, qd0 = np.array([0.2, 1.9]), np.array([1.0, -1.0])
    sim = SimulatedArm(model, q0, qd0)
    e0 = kinetic_energy(model, q0, qd0)
    worst = 0.0
    for k in range(int(round(duration_s / h))):
        sim.step(k * h, np.zeros(2), h)
        worst = max(worst, abs(kinetic_energy(model, sim.q, sim.qd) - e0) / e0)
    return worst


@pytest.mark.parametrize('payload_kg', [0.0, PAYLOAD_KG], ids=['master', 'slave'])
def test_free_motion_conserves_kinetic_energy(payload_kg: float) -> None:
    params = TwoLinkParams(payload_kg=payload_kg)
    coarse, fine = (energy_drift(TwoLinkArm(params), h) for h in (2e-3, 1e-3))
    # What drift there is, is RK4's: it falls 2⁴ = 16x when the step halves (a modelling
    # error would not depend on h). 12-20 allows for higher-order terms.
    assert 12.0 <= coarse / fine <= 20.0, (coarse, fine)
    # RK4's error is ~(ω h)⁴ ω T; near cos Δ = ±1 the slave's effective ω reaches ~10 rad/s:
    # (1e-2)⁴ x 30 = 3e-7 at h = 1 ms. 1e-5 leaves margin.
    assert fine < 1e-5
    # With C flipped, dE/dt = 2 q̇ᵀ C ≠ 0: the same check fails by orders of magnitude.
    bad = energy_drift(FlippedCoriolisArm(params), 1e-3)
    assert bad > 1e-2
    assert bad > 1e4 * fine


# Each case is a motion (the slave carries the 30 kg payload) driven by a smooth
# time-varying d(t), with speeds up to ~1.5 rad/s and q2 - q1 swinging by ~1 rad: nonlinear,
# but away from cos(q2 - q1) = ±1, where the state error of any integrator is amplified
# and the asymptotic regime starts at much smaller steps.
RK4_CASES = {'master': (master_arm, 0.1, (50, 100, 200)),
             'slave': (slave_arm, 1.0, (100, 200, 400))}


@pytest.mark.parametrize('case', list(RK4_CASES))
def test_rk4_is_fourth_order_on_a_nonlinear_arm_motion(case: str) -> None:
    make_arm, amplitude, step_counts = RK4_CASES[case]
    arm = make_arm()
    d = Sinusoid([0.0, 0.0], [amplitude, amplitude], [2.0, 3.0], [0.0, 1.0])
    x0 = np.array([0.2, 1.9, 0.5, 0.5])
    T = 2.0

    def f(t: float, x: np.ndarray) -> np.ndarray:
        return np.concatenate((x[2:], arm.forward_dynamics(x[:2], x[2:], d.value(t))))

    ref = solve_ivp(f, (0.0, T), x0, method='DOP853', rtol=1e-13, atol=1e-13).y[:, -1]
    errors = []
    for steps in step_counts:
        h = T / steps
        sim = SimulatedArm(arm, x0[:2], x0[2:], disturbance=d)
        x = x0.copy()
        for k in range(steps):
            sim.step(k * h, np.zeros(2), h)
            x = rk4_step(f, k * h, x, h)
        # The plant is RK4 with d(t) at each stage's own time: the same arithmetic.
        assert_allclose(sim.x, x, rtol=0, atol=1e-13)
        errors.append(float(np.linalg.norm(x - ref)))
    # The reference is good to ~1e-12; the smallest error must be well above it.
    assert errors[-1] > 1e-10
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # 2⁴ = 16 in the asymptotic regime; higher-order terms move it by a few units.
    assert all(12.0 <= r <= 20.0 for r in ratios), (errors, ratios)


@pytest.mark.parametrize('input_kind', ['torque', 'tip_force'])
def test_batched_arm_equals_arms_stepped_one_by_one(input_kind: str) -> None:
    # A batch (B, n) is B independent arms: the same arithmetic, row by row.
    model = slave_arm() if input_kind == 'torque' else master_arm()
    d = Sinusoid([1.0, -1.0], [2.0, 1.0], [2.0, 3.0], [0.0, 1.0])
    rng = np.random.default_rng(RNG_SEED + 3)
    q0, qd0 = rng.uniform(-1.0, 1.0, (3, 2)), rng.uniform(-1.0, 1.0, (3, 2))
    u = rng.uniform(-2.0, 2.0, (3, 2))
    batch = SimulatedArm(model, q0, qd0, disturbance=d, input_kind=input_kind, substeps=2)
    singles = [SimulatedArm(model, q0[b], qd0[b], disturbance=d, input_kind=input_kind,
                            substeps=2) for b in range(3)]
    h = 1e-3
    for k in range(50):
        u_next = u * math.cos(0.01 * (k + 1))
        batch.step(k * h, u * math.cos(0.01 * k), h, u_next)
        for b, arm in enumerate(singles):
            arm.step(k * h, u[b] * math.cos(0.01 * k), h, u_next[b])
    assert batch.x.shape == (3, 4)
    # Row-wise the same float operations: equal to a few ulps.
    assert_allclose(batch.x, np.array([a.x for a in singles]), rtol=1e-14, atol=1e-14)
    assert_allclose(batch.acceleration(0.05, u), np.array(
        [a.acceleration(0.05, u[b]) for b, a in enumerate(singles)]), rtol=1e-12, atol=1e-12)


# -- the profiles -------------------------------------------------------------------------
def fd_derivative(f: Callable[[float], np.ndarray], t: float, h: float = 1e-4) -> np.ndarray:
    """Fourth-order central difference: truncation h⁴ |f⁽⁵⁾| / 30, round-off ~eps |f| / h."""
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


PROFILES = {
    'paper_force': (PaperHumanForce(), np.linspace(0.0, 30.0, 41)),
    'paper_disturbance': (PaperDisturbance(), np.linspace(0.0, 60.0, 41)),
    'constant': (Constant([1.0, -2.0]), np.linspace(0.0, 5.0, 11)),
    # Away from the kinks at 1 s and 1.5 s (more than 2 h = 2e-4 away).
    'step_ramp': (Step([1.0, 0.0], [3.0, -4.0], 1.0, 0.5),
                  np.array([0.2, 0.99, 1.01, 1.2, 1.49, 1.51, 3.0])),
    'step_ideal': (Step([1.0, 0.0], [3.0, -4.0], 1.0), np.array([0.5, 0.999, 1.001, 2.0])),
    'sinusoid': (Sinusoid([1.0, 2.0], [3.0, 0.5], [0.7, 4.0], [0.1, -1.0]),
                 np.linspace(0.0, 10.0, 41)),
    # Before and after the end of the sweep at 4 s.
    'chirp': (Chirp([0.5, -1.0], [2.0, 3.0], 0.1, 3.0, 4.0),
              np.array([0.0003, 0.5, 1.7, 3.2, 3.99, 4.01, 4.5, 7.3])),
    'noise': (BandLimitedNoise([0.0, 1.0], [2.0, 0.5], 5.0, seed=3),
              np.linspace(0.0, 10.0, 41)),
}


@pytest.mark.parametrize('name', list(PROFILES))
def test_profile_derivative_equals_finite_difference(name: str) -> None:
    profile, ts = PROFILES[name]
    for t in ts:
        num = fd_derivative(profile.value, float(t))
        # Values <= ~100 and frequencies <= ~2π 5 rad/s: h⁴ ω⁵ |f| / 30 ~ 3e-11 x 1e2 and
        # round-off ~1e-10; 1e-6 relative to the derivative's scale covers both.
        scale = 1.0 + float(np.abs(profile.derivative(float(t))).max())
        assert_allclose(profile.derivative(float(t)), num, rtol=0, atol=1e-6 * scale,
                        err_msg=f'{name} at t = {t}')
        assert profile.value(float(t)).shape == profile.derivative(float(t)).shape


@pytest.mark.parametrize(('name', 'kinks'), [('step_ramp', (1.0, 1.5)), ('chirp', (4.0,))])
def test_profiles_are_continuous_at_their_kinks(name: str, kinks: tuple[float, ...]) -> None:
    # The derivative check stays away from these points; the value must not jump there
    # (the chirp keeps a continuous phase past the end of its sweep). Slopes are <= ~60 /s,
    # so 2e-9 s apart the values differ by < 1e-6.
    profile, _ = PROFILES[name]
    for t in kinks:
        assert_allclose(profile.value(t - 1e-9), profile.value(t + 1e-9), rtol=0, atol=1e-6)


def test_paper_profiles_equal_sinusoids_with_the_printed_coefficients() -> None:
    force = Sinusoid([0.0, 0.0], [0.2, 2.0], [0.5, 0.5], [math.pi / 2, 0.0])  # (45)
    dist = Sinusoid([10.0, 50.0], [20.0, 20.0], [0.1, 2.0], [0.0, 0.0])  # (47)
    for t in np.linspace(0.0, 100.0, 257):
        for paper, ref in ((PaperHumanForce(), force), (PaperDisturbance(), dist)):
            # cos(x) = sin(x + π/2) in floats: a few ulps of the amplitude.
            assert_allclose(paper.value(t), ref.value(t), rtol=0, atol=1e-12)
            assert_allclose(paper.derivative(t), ref.derivative(t), rtol=0, atol=1e-12)


def test_band_limited_noise_is_reproducible_per_seed() -> None:
    ts = np.linspace(0.0, 20.0, 101)
    a = [BandLimitedNoise([0.0], [1.0], 2.0, seed=7).value(t) for t in ts]
    b = [BandLimitedNoise([0.0], [1.0], 2.0, seed=7).value(t) for t in ts]
    c = [BandLimitedNoise([0.0], [1.0], 2.0, seed=8).value(t) for t in ts]
    assert_allclose(a, b, rtol=0, atol=0)
    assert np.max(np.abs(np.array(a) - np.array(c))) > 0.1


def sampled_noise(noise: BandLimitedNoise, duration_s: float, fs_hz: float) -> np.ndarray:
    ts = np.arange(0.0, duration_s, 1.0 / fs_hz)
    return np.array([noise.value(float(t)) for t in ts])


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_band_limited_noise_has_rms_sigma_and_no_content_above_cutoff(seed: int) -> None:
    sigma = np.array([2.0, 0.5])
    cutoff = 5.0
    fs, duration = 40.0, 800.0
    x = sampled_noise(BandLimitedNoise([3.0, -1.0], sigma, cutoff, seed=seed), duration, fs)
    x = x - np.array([3.0, -1.0])
    # The mean square of Σ a_k sin(ω_k t + φ_k) over T is Σ a_k²/2 = σ² up to cross terms of
    # relative size ~1 / (T Δω): 32 frequencies in 5 Hz are ~0.16 Hz apart, so
    # 1 / (800 x 2π x 0.16) ~ 1e-3 per pair and a few % in all (close pairs and the
    # lowest frequencies dominate); 5 % is the tolerance.
    assert_allclose(np.sqrt(np.mean(x**2, axis=0)), sigma, rtol=0.05)
    # Hann-windowed spectrum: leakage falls as 1/f³, so bins > 0.5 Hz (400 bins) beyond a
    # component hold < 1e-8 of its power.
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))[:, None], axis=0)) ** 2
    f = np.fft.rfftfreq(len(x), 1.0 / fs)
    above = spec[f > 1.1 * cutoff].sum(axis=0) / spec.sum(axis=0)
    assert np.all(above < 1e-6), above
    # The same measure sees the noise's own band, so it could fail: a noise with cutoff
    # 10 Hz has ~half its power above 5.5 Hz.
    wide = sampled_noise(BandLimitedNoise([0.0, 0.0], sigma, 2 * cutoff, seed=seed), duration,
                         fs)
    wspec = np.abs(np.fft.rfft(wide * np.hanning(len(wide))[:, None], axis=0)) ** 2
    assert np.all(wspec[f > 1.1 * cutoff].sum(axis=0) / wspec.sum(axis=0) > 0.1)
