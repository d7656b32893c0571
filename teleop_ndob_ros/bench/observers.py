"""Each observer's cost per step (``ndob.observer``: NDOB, momentum, both), beside a baseline
from the same run.

A short paper run is simulated once, and its samples ``(q, q̇, τ_applied)`` are kept. Each
observer (through :class:`~teleop_ndob_ros.core.momentum.ObserverSet`, as the ``ndob`` node
calls it, and the NDOB alone, as the offline loop's default) is then reset and driven over
those same samples, timed as the best of ``repeats`` passes (``time.process_time``: CPU,
so another job on the machine does not count). The baseline, in the same process and
pass structure: the offline loop's whole step (``simulate_discrete`` of the same setup,
CPU per step), so ``share_of_loop`` says what the observer costs of one step; and the bare
pass over the samples with no observer (``empty_us_per_step``), the harness's own cost,
subtracted from each figure. A bench figure, never a test.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from ..core.momentum import MomentumObserver, ObserverSet
from ..core.ndob import NonlinearDisturbanceObserver
from ..core.simulation import LoopSetup, simulate_discrete

#: the observers timed, as :data:`~teleop_ndob_ros.core.momentum.OBSERVERS` plus the NDOB
#: called directly (the offline loop's default, no ObserverSet around it)
VARIANTS = ('ndob_direct', 'ndob', 'momentum', 'both')


def _make(setup: LoopSetup, variant: str) -> Any:
    model, L = setup.ndob_model, setup.L
    if variant == 'ndob_direct':
        return NonlinearDisturbanceObserver(model, L)
    ndob = None if variant == 'momentum' else NonlinearDisturbanceObserver(model, L)
    mom = None if variant == 'ndob' else MomentumObserver(model, setup.momentum_gain)
    used = 'momentum' if variant == 'momentum' else 'ndob'
    return ObserverSet(ndob, mom, used, keep_history=False)


def _pass_cpu_s(obs: Any, samples: list[tuple[Any, Any, Any]], h: float) -> float:
    t0 = time.process_time()
    if obs is None:  # the baseline pass: the same iteration, no observer
        for _q, _qd, _tau in samples:
            pass
        return time.process_time() - t0
    q0, qd0, _ = samples[0]
    obs.reset_c(q0, qd0)
    update = obs.update_c
    for q, qd, tau in samples[1:]:
        update(q, qd, tau, h)
    return time.process_time() - t0


def measure_observers(setup: LoopSetup, *, repeats: int = 5) -> dict[str, Any]:
    """The observers' cost per step and the same-run baselines (module docstring).

    :param setup: the loop to take the samples from (its ``duration_s`` sets the pass).
    :param repeats: passes per observer; the best is kept.
    :return: ``us_per_step`` per :data:`VARIANTS`, ``empty_us_per_step``,
        ``loop_us_per_step`` (CPU), ``share_of_loop`` per variant, ``steps``, ``arm``.
    """
    t0 = time.process_time()
    res = simulate_discrete(dataclasses.replace(setup, observer='ndob', estimate_used='ndob',
                                                estimate_felt=None, feedback=None))
    loop_s = time.process_time() - t0
    n = res.q.shape[1]
    steps = len(res.t) - 1
    samples = [(tuple(res.q[k].tolist()), tuple(res.qd[k].tolist()),
                tuple(res.tau_applied[k - 1].tolist()) if k else (0.0,) * n)
               for k in range(len(res.t))]
    h = 1.0 / setup.rate_hz
    empty = min(_pass_cpu_s(None, samples, h) for _ in range(repeats)) / steps
    per: dict[str, float] = {}
    for v in VARIANTS:
        best = min(_pass_cpu_s(_make(setup, v), samples, h) for _ in range(repeats))
        per[v] = max(best / steps - empty, 0.0) * 1e6
    loop_us = loop_s / steps * 1e6
    return {'steps': steps, 'arm': type(setup.ndob_model).__name__, 'repeats': repeats,
            'us_per_step': per, 'empty_us_per_step': empty * 1e6,
            'loop_us_per_step': loop_us,
            'share_of_loop': {v: per[v] / loop_us for v in VARIANTS}}
