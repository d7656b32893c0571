"""The stacked RK4 of URDF arms (core/stacked_rk4.py): the compiled kernels give the bits of
the same functions run as plain Python (no FMA contraction, nothing reordered), and the
stacked step integrates the plant's own ODE (the component-form RK4 of core/integrators.py
on the model's forward dynamics and Jacobian)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core import stacked_rk4
from teleop_ndob_ros.core.integrators import rk4_hold
from teleop_ndob_ros.core.linalg import add_c
from teleop_ndob_ros.core.plant import SimulatedArm, joint_torque_from_tip_force_c, step_pair_c
from teleop_ndob_ros.core.profiles import disturbance_at_c
from teleop_ndob_ros.scenario import loop_setup

pytest.importorskip('pinocchio')


def _setup() -> object:
    return loop_setup(load_rig(scenario='ur5_payload', overrides={'common': {
        'duration_s': 0.2, 't_from_s': 0.1}}))


def _run(s: object, steps: int, substeps: int = 1) -> list[tuple[tuple[float, ...], ...]]:
    # a master (ramped tip force, friction, a feedback torque) and a slave (held torque,
    # a time-varying disturbance) stepped together, then the slave alone
    master = SimulatedArm(s.master, s.q0_master, np.full(6, 0.3), input_kind='tip_force',  # type: ignore[attr-defined]
                          substeps=substeps)
    slave = SimulatedArm(s.slave, s.q0_slave, np.linspace(-0.5, 0.5, 6),  # type: ignore[attr-defined]
                         disturbance=s.disturbance, substeps=substeps)  # type: ignore[attr-defined]
    rng = np.random.default_rng(7)
    h = 1e-3
    force = tuple(rng.uniform(-20.0, 20.0, 3).tolist())
    out = []
    for k in range(steps):
        t = k * h
        force_next = tuple(rng.uniform(-20.0, 20.0, 3).tolist())
        tau = tuple(rng.uniform(-30.0, 30.0, 6).tolist())
        master.joint_torque_c = tuple(rng.uniform(-1.0, 1.0, 6).tolist()) if k % 2 else None
        out.append((master.acceleration_c(t, force),))
        step_pair_c(master, slave, t, force, force_next, tau, h)
        slave.step_c(t + h, tau, h)
        out.append((master.xc, slave.xc))
        force = force_next
    return out


@pytest.mark.parametrize('substeps', [1, 2])
def test_the_compiled_kernels_give_the_bits_of_plain_python(
        monkeypatch: pytest.MonkeyPatch, substeps: int) -> None:
    pytest.importorskip('numba')
    monkeypatch.setenv('TELEOP_NDOB_JIT', '1')  # compiled, whatever the caller's setting
    s = _setup()
    monkeypatch.setattr(stacked_rk4.KERNELS, 'active', None)
    compiled = _run(s, 30, substeps)
    assert stacked_rk4.kernels() is not stacked_rk4.KERNELS.plain
    monkeypatch.setattr(stacked_rk4.KERNELS, 'active', stacked_rk4.KERNELS.plain)
    plain = _run(s, 30, substeps)
    assert compiled == plain  # every float, bit for bit
    assert np.ptp(np.array(plain[-1][1])) > 0.1  # the arms moved


def test_the_stacked_step_integrates_the_plants_ode() -> None:
    # The same RK4 on the component forms (model.forward_dynamics_c, the Jacobian's
    # transpose product of plant.py, the disturbance profile): an independent statement of
    # ẋ = (q̇, q̈(q, q̇, Jᵀ F(t) + d(t))), so the two agree to rounding.
    s = _setup()
    master = SimulatedArm(s.master, s.q0_master, np.full(6, 0.3), input_kind='tip_force')  # type: ignore[attr-defined]
    slave = SimulatedArm(s.slave, s.q0_slave, np.linspace(-0.5, 0.5, 6),  # type: ignore[attr-defined]
                         disturbance=s.disturbance)  # type: ignore[attr-defined]
    fd_m, fd_s = s.master.forward_dynamics_c, s.slave.forward_dynamics_c  # type: ignore[attr-defined]
    dist = disturbance_at_c(s.disturbance)  # type: ignore[attr-defined]
    n, h = 6, 1e-3
    F0, F1 = (3.0, -2.0, 5.0), (4.0, -1.0, 2.0)
    tau = tuple(np.linspace(-10.0, 10.0, 6).tolist())
    xm, xs = master.xc, slave.xc

    def f_master(t: float, x: tuple[float, ...]) -> tuple[float, ...]:
        F = tuple(a + (b - a) / h * t for a, b in zip(F0, F1))
        q, qd = x[:n], x[n:]
        return qd + fd_m(q, qd, joint_torque_from_tip_force_c(s.master.jacobian_c, q, F))  # type: ignore[attr-defined]

    def f_slave(t: float, x: tuple[float, ...]) -> tuple[float, ...]:
        q, qd = x[:n], x[n:]
        return qd + fd_s(q, qd, add_c(tau, dist(t, q)))

    step_pair_c(master, slave, 0.0, F0, F1, tau, h)
    assert_allclose(master.xc, rk4_hold(f_master, 0.0, xm, h), rtol=0, atol=1e-12)
    assert_allclose(slave.xc, rk4_hold(f_slave, 0.0, xs, h), rtol=0, atol=1e-12)


def test_a_sinusoid_written_into_a_buffer_is_its_value() -> None:
    # Sinusoid.value_into (the stacked step's disturbance) writes only the components with
    # an amplitude: after a first full write the buffer is value_c at every later time.
    from teleop_ndob_ros.core.profiles import Sinusoid

    p = Sinusoid([1.0, 2.0, 3.0, 4.0], [0.0, 5.0, 0.0, -2.0], [1.0, 2.0, 3.0, 0.5],
                 [0.0, 0.3, 0.0, 1.0])
    buf = np.array(p.value_c(0.0))
    for t in np.linspace(0.0, 7.0, 29).tolist():
        p.value_into(t, buf)
        assert tuple(buf.tolist()) == p.value_c(t)
    assert np.ptp(buf) > 0.0
