"""Variable-h NDOB discretisation and the homing move: two independent computations agree,
and the properties the docstrings state hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_ndob_ros.core.errors import CoreError
from teleop_ndob_ros.core.homing import HomingMove
from teleop_ndob_ros.core.ndob import (
    NonlinearDisturbanceObserver,
    _SpectralDisc,
    discretize,
    discretize_spectral,
    spectral_form,
)
from teleop_ndob_ros.core.robot import TwoLinkArm, TwoLinkParams

GAINS = {
    'diagonal': np.diag([5.0, 8.0]),
    'complex_pair': np.array([[3.0, 1.0], [-2.0, 4.0]]),
    'nonsymmetric': np.array([[10.0, 2.0], [0.5, 7.0]]),
    'repeated': np.diag([50.0, 50.0]),
}
H_S = (1e-6, 1e-3, 1.37e-3, 0.05, 2.0)


@pytest.mark.parametrize('name', sorted(GAINS))
def test_spectral_discretisation_equals_expm(name: str) -> None:
    L = GAINS[name]
    sp = spectral_form(L)
    assert sp is not None
    fast = _SpectralDisc(sp)
    for h in H_S:
        Phi, Gam = discretize(L, h)
        P2, G2 = discretize_spectral(sp, h)
        P3, G3 = fast(h)
        np.testing.assert_allclose(P2.real, Phi, rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.array(P3), Phi, rtol=0, atol=1e-13)
        # Γ ≈ h for small h: compare relative to h
        np.testing.assert_allclose(G2.real / h, Gam / h, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(G3) / h, Gam / h, rtol=0, atol=1e-12)


def test_a_defective_gain_falls_back_to_expm() -> None:
    L = np.array([[4.0, 1.0], [0.0, 4.0]])  # a Jordan block: not diagonalisable
    assert spectral_form(L) is None
    model = TwoLinkArm(TwoLinkParams(payload_kg=30.0))
    obs = NonlinearDisturbanceObserver(model, L, variable_h=True)
    ref = NonlinearDisturbanceObserver(model, L)
    q, qd = np.array([0.1, 1.4]), np.array([0.2, -0.3])
    obs.reset(q, qd)
    ref.reset(q, qd)
    np.testing.assert_array_equal(obs.update(q, qd, np.ones(2), 1.3e-3),
                                  ref.update(q, qd, np.ones(2), 1.3e-3))


def test_variable_h_observer_equals_the_expm_observer_on_a_jittery_stream() -> None:
    model = TwoLinkArm(TwoLinkParams(payload_kg=30.0))
    L = GAINS['complex_pair']
    fast = NonlinearDisturbanceObserver(model, L, variable_h=True)
    ref = NonlinearDisturbanceObserver(model, L)
    rng = np.random.default_rng(0)
    q, qd = np.array([0.1, 1.4]), np.array([0.2, -0.3])
    fast.reset(q, qd)
    ref.reset(q, qd)
    for i in range(200):
        h = 2e-3 * (1.0 + 0.3 * rng.uniform(-1, 1))  # 500 Hz with 30 % jitter
        q = q + h * qd
        qd = qd + h * np.array([math.sin(i / 10), math.cos(i / 7)])
        tau = np.array([10.0 * math.sin(i / 20), 3.0])
        np.testing.assert_allclose(fast.update(q, qd, tau, h), ref.update(q, qd, tau, h),
                                   rtol=1e-10, atol=1e-10)


def test_homing_move_respects_the_speed_and_ends_at_rest_at_the_goal() -> None:
    a, b, v = np.array([-0.2, 1.5]), np.array([0.1, 1.2]), 0.6
    move = HomingMove(a, b, v)
    assert move.duration_s == pytest.approx(0.3 * math.pi / (2 * v))
    ts = np.linspace(0.0, move.duration_s, 2001)
    qs = np.array([move.sample(t)[0] for t in ts])
    qds = np.array([move.sample(t)[1] for t in ts])
    qdds = np.array([move.sample(t)[2] for t in ts])
    assert np.abs(qds).max() <= v * (1 + 1e-12)
    assert np.abs(qds).max() == pytest.approx(v, rel=1e-5)  # the bound is reached, not more
    np.testing.assert_allclose(qs[0], a)
    np.testing.assert_allclose(move.sample(move.duration_s + 1.0)[0], b)
    np.testing.assert_array_equal(move.sample(move.duration_s + 1.0)[1], 0.0)
    # q̇ and q̈ are the derivatives of q (central differences)
    dt = ts[1] - ts[0]
    np.testing.assert_allclose(np.gradient(qs, dt, axis=0)[1:-1], qds[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(qds, dt, axis=0)[1:-1], qdds[1:-1], atol=1e-3)


def test_homing_move_rejects_bad_input() -> None:
    with pytest.raises(CoreError, match='speed'):
        HomingMove([0.0, 0.0], [1.0, 1.0], 0.0)
    with pytest.raises(CoreError, match='finite poses'):
        HomingMove([0.0, math.nan], [1.0, 1.0], 1.0)
