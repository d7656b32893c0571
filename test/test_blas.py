"""core/blas.py: inside ``one_blas_thread`` every BLAS the process loaded runs one thread,
scipy's own OpenBLAS included (it loads with ``scipy.linalg``), and the caller's settings
come back after; the offline loop runs inside it."""

from __future__ import annotations

from typing import Any

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from teleop_ndob_ros.core import simulation
from teleop_ndob_ros.core.blas import one_blas_thread


def _blas() -> dict[str, int]:
    return {lib['filepath']: lib['num_threads'] for lib in threadpool_info()
            if lib['user_api'] == 'blas'}


def test_every_blas_runs_one_thread_inside_and_the_callers_setting_returns() -> None:
    with threadpool_limits(limits=2, user_api='blas'):
        before = _blas()
        with one_blas_thread():
            inside = _blas()
        after = _blas()
    assert any('scipy' in path for path in inside)  # scipy's OpenBLAS is loaded and covered
    assert inside and set(inside.values()) == {1}
    assert {path: after[path] for path in before} == before


def test_the_offline_loop_runs_with_one_blas_thread(monkeypatch: Any) -> None:
    seen: list[dict[str, int]] = []
    run_loop = simulation.run_loop

    def spy(*args: Any, **kwargs: Any) -> Any:
        seen.append(_blas())
        return run_loop(*args, **kwargs)

    monkeypatch.setattr(simulation, 'run_loop', spy)
    from teleop_ndob_ros.config import load_rig
    from teleop_ndob_ros.scenario import loop_setup

    with threadpool_limits(limits=2, user_api='blas'):
        res = simulation.simulate_discrete(loop_setup(load_rig(
            scenario='paper', overrides={'common': {'duration_s': 0.05, 't_from_s': 0.02}})))
    assert seen and set(seen[0].values()) == {1}
    assert np.isfinite(res.q).all()
