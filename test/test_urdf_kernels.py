"""The observer's and the controller's kernels on one URDF arm (core/ndob.py, core/ttc.py):
compiled, they give the bits of the same functions run as plain Python, over a whole
closed-loop run; and the array path they serve agrees with the component path, which
computes (10)-(15) and (20) from the model's own M, C + f + g and Ṁ q̇ (no kernel)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core import ndob, ttc
from teleop_ndob_ros.core.ndob import NonlinearDisturbanceObserver
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.core.ttc import TrajectoryTrackingController
from teleop_ndob_ros.scenario import loop_setup

pytest.importorskip('pinocchio')

_FIELDS = ('q_m', 'q', 'qd', 'tau', 'tau_applied', 'd_hat')


def _setup() -> object:
    return loop_setup(load_rig(scenario='ur5_payload', overrides={'common': {
        'duration_s': 0.3, 't_from_s': 0.1}}))


def test_compiled_observer_and_controller_kernels_give_the_bits_of_plain_python(
        monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip('numba')
    monkeypatch.setenv('TELEOP_NDOB_JIT', '1')  # compiled, whatever the caller's setting
    s = _setup()
    for mod in (ndob, ttc):
        monkeypatch.setattr(mod.KERNELS, 'active', None)
    compiled = simulate_discrete(s)  # type: ignore[arg-type]
    for mod in (ndob, ttc):
        assert mod.KERNELS.get() is not mod.KERNELS.plain
        monkeypatch.setattr(mod.KERNELS, 'active', mod.KERNELS.plain)
    plain = simulate_discrete(s)  # type: ignore[arg-type]
    for name in _FIELDS:  # every float, bit for bit
        assert np.array_equal(getattr(compiled, name), getattr(plain, name), equal_nan=True), name
    assert np.ptp(plain.d_hat) > 0.1  # the observer estimated something


def _float64(v: np.ndarray) -> tuple[np.float64, ...]:
    # numpy scalars: the observer and the controller take their component path
    return tuple(np.float64(x) for x in v)


def test_the_array_path_agrees_with_the_component_path() -> None:
    s = _setup()
    model = s.ndob_model  # type: ignore[attr-defined]
    n = model.n
    rng = np.random.default_rng(3)
    arr = NonlinearDisturbanceObserver(model, s.L)  # type: ignore[attr-defined]
    comp = NonlinearDisturbanceObserver(model, s.L)  # type: ignore[attr-defined]
    q, qd = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
    d0 = tuple(rng.uniform(-2.0, 2.0, n).tolist())
    assert_allclose(arr.reset_c(tuple(q.tolist()), tuple(qd.tolist()), d0),
                    comp.reset_c(_float64(q), _float64(qd), d0), rtol=0, atol=1e-9)
    for _ in range(50):
        q = q + 1e-3 * qd
        qd = qd + rng.uniform(-0.05, 0.05, n)
        tau = tuple(rng.uniform(-30.0, 30.0, n).tolist())
        a = arr.update_c(tuple(q.tolist()), tuple(qd.tolist()), tau, 1e-3)
        c = comp.update_c(_float64(q), _float64(qd), tau, 1e-3)
        assert_allclose(a, c, rtol=1e-10, atol=1e-9)
    assert_allclose(arr.delta, comp.delta, rtol=1e-10, atol=1e-9)  # the state itself

    ctl = TrajectoryTrackingController(model, s.p1, s.p2)  # type: ignore[attr-defined]
    q_m, qd_m, qdd_m = (rng.uniform(-1.0, 1.0, n) for _ in range(3))
    d_hat = tuple(rng.uniform(-5.0, 5.0, n).tolist())
    for d in (d_hat, None):
        a = ctl.torque_c(tuple(q.tolist()), tuple(qd.tolist()), q_m, qd_m, qdd_m, d)
        c = ctl.torque_c(_float64(q), _float64(qd), _float64(q_m), _float64(qd_m),
                         _float64(qdd_m), d)
        assert_allclose(a, c, rtol=1e-10, atol=1e-9)
