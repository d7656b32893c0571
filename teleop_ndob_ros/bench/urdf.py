"""Offline speed of a URDF arm (the ``ur5_payload`` scenario) beside its unavoidable kernel.

``urdf_kernel_us_per_step`` is the bare cost of the Pinocchio calls one loop step makes,
nothing else: the calls of :data:`KERNEL_FUNCTIONS` are counted per function and per model
(master, slave, the observer's and controller's nominal model) during a short run of the
loop (each function wrapped by a counter), then each (function, model) pair is timed alone
in a tight loop, from Python, with the model's own data object reused, at that model's arm
state in the middle of the run (the master's models at the master's state, the others at
the slave's); ``Σ count × cost / steps`` is the kernel. For ``ur5_payload`` one step makes
8 ``aba`` (4 RK4 stages per arm; the master's first stage is the acceleration the sample
already computed), 4 ``computeFrameJacobian`` (the master's ``Jᵀ F_H``, one per stage) and
one each of ``crba``, ``nonLinearEffects`` and ``computeCoriolisMatrix`` (``M``, ``C + g``
and ``Ṁ q̇`` of the slave's sample, shared by the observer and the controller).
``urdf_overhead_ratio`` is the loop's CPU time per step (the best of ``loop_runs`` runs) over
that kernel (goal ≤ 3): everything else the loop does in Python (RK4 arithmetic, friction,
``Jᵀ F`` products, observer and controller products, conversions, bookkeeping). Both from
the same process, so the machine's load cancels in the ratio. A bench figure, never a test.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

#: Pinocchio functions :class:`~teleop_ndob_ros.core.urdf.UrdfArm` calls in a loop step.
KERNEL_FUNCTIONS = ('crba', 'nonLinearEffects', 'computeGeneralizedGravity',
                    'computeCoriolisMatrix', 'aba', 'computeFrameJacobian')


@contextmanager
def counting(calls: Counter[tuple[str, int]]) -> Iterator[None]:
    """Count the calls of :data:`KERNEL_FUNCTIONS` made inside the block, per
    ``(function name, id of the Pinocchio model)`` (a model is the calls' first argument)."""
    import pinocchio as pin

    originals = {name: getattr(pin, name) for name in KERNEL_FUNCTIONS}

    def wrap(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def counted(*args: Any) -> Any:
            calls[name, id(args[0])] += 1
            return fn(*args)
        return counted

    try:
        for name, fn in originals.items():
            setattr(pin, name, wrap(name, fn))
        yield
    finally:
        for name, fn in originals.items():
            setattr(pin, name, fn)


def _bare_cost_us(model: Any, q: np.ndarray, qd: np.ndarray, repeats: int,
                  names: Iterable[str] = KERNEL_FUNCTIONS) -> dict[str, float]:
    # Each of ``names`` on the arm's model and data at (q, q̇): the best of 3 tight loops.
    import pinocchio as pin

    m, d = model.model, model.data
    tau = np.zeros(model.n)
    ee = model._ee
    args: dict[str, tuple[Any, ...]] = {
        'crba': (m, d, q), 'nonLinearEffects': (m, d, q, qd),
        'computeGeneralizedGravity': (m, d, q), 'computeCoriolisMatrix': (m, d, q, qd),
        'aba': (m, d, q, qd, tau),
        'computeFrameJacobian': (m, d, q, ee, pin.LOCAL_WORLD_ALIGNED)}
    out = {}
    for name in names:
        fn, a = getattr(pin, name), args[name]
        best = float('inf')
        for _ in range(3):
            t0 = time.process_time()
            for _ in range(repeats):
                fn(*a)
            best = min(best, (time.process_time() - t0) / repeats)
        out[name] = best * 1e6
    return out


def measure_offline_urdf(duration_s: float = 5.0, *, scenario: str = 'ur5_payload',
                         count_s: float = 0.2, repeats: int = 20000,
                         loop_runs: int = 3) -> dict[str, Any]:
    """``offline_urdf_steps_per_s`` (wall and CPU), ``urdf_kernel_us_per_step``,
    ``urdf_overhead_ratio`` and the call counts per step, for ``scenario``. The loop is
    timed ``loop_runs`` times and the best run (least CPU time) is kept, as each kernel call
    is the best of 3 tight loops: on a shared host both figures are then their least-disturbed
    measurement. ``urdf_loop_us_per_step_cpu_runs`` lists every run."""
    from ..config import load_rig
    from ..core.simulation import simulate_discrete
    from ..scenario import loop_setup

    def setup_for(seconds: float) -> Any:
        rig = load_rig(scenario=scenario, overrides={'common': {
            'duration_s': seconds, 't_from_s': min(seconds / 2, 1.0)}})
        return loop_setup(rig)

    calls: Counter[tuple[str, int]] = Counter()
    short = setup_for(count_s)
    with counting(calls):
        res = simulate_discrete(short)
    setup = setup_for(duration_s)
    runs = []
    for _ in range(max(1, loop_runs)):
        w0, c0 = time.perf_counter(), time.process_time()
        simulate_discrete(setup)
        runs.append((time.process_time() - c0, time.perf_counter() - w0))
    cpu, wall = min(runs)  # the best run, as the kernel's best of 3 loops
    k = len(res.t) // 2
    state = {'master': (res.q_m[k], res.qd_m[k]), 'slave': (res.q[k], res.qd[k])}
    arms = {}  # id(Pinocchio model) -> (UrdfArm, which arm's state)
    for name in ('ttc_model', 'ndob_model', 'slave', 'master'):
        arm = getattr(short, name)
        if hasattr(arm, 'model'):
            arms[id(arm.model)] = (arm, 'master' if name == 'master' else 'slave')
    costs: dict[tuple[str, int], float] = {}
    for model_id in {m for _, m in calls}:
        arm, which = arms[model_id]
        q, qd = state[which]
        names = [name for name, m in calls if m == model_id]
        for name, us in _bare_cost_us(arm, np.ascontiguousarray(q), np.ascontiguousarray(qd),
                                      repeats, names).items():
            costs[name, model_id] = us
    per_step: dict[str, float] = {}
    spent: dict[str, float] = {}  # µs per step, per function
    for key, count in calls.items():
        per_step[key[0]] = per_step.get(key[0], 0.0) + count / short.steps
        spent[key[0]] = spent.get(key[0], 0.0) + count / short.steps * costs[key]
    kernel = sum(spent.values())
    cost = {name: spent[name] / per_step[name] for name in per_step}  # mean µs per call
    slave = setup.slave
    loop_us = cpu / setup.steps * 1e6
    return {
        'offline_urdf_steps_per_s': setup.steps / wall,
        'offline_urdf_steps_per_s_cpu': setup.steps / cpu,
        'urdf_loop_us_per_step_cpu': loop_us,
        'urdf_loop_us_per_step_cpu_runs': [c / setup.steps * 1e6 for c, _ in runs],
        'urdf_kernel_us_per_step': kernel,
        'urdf_overhead_ratio': loop_us / kernel,
        'urdf_calls_per_step': per_step,
        'urdf_call_cost_us': cost,
        'scenario': scenario, 'joints': slave.n, 'duration_s': duration_s,
    }


def measure_realtime_urdf(duration_s: float = 4.0, *, rate_hz: float = 1000.0,
                          scenario: str = 'ur5_payload', repeats: int = 1
                          ) -> dict[str, list[dict[str, Any]]]:
    """Realtime figures (missed periods, latency, achieved rate, CPU per node, verdict) of
    ``scenario`` beside the paper rig's, in the default layout (one process per node, the
    events executor), runs alternated ``repeats`` times so the machine's load falls on both.
    A bench figure, never a test."""
    from ..config import load_config, resolve
    from ..graph.runner import run_graph
    from ..graph.verdict import Thresholds

    common = {'duration_s': duration_s, 'rate_hz': rate_hz, 't_from_s': duration_s / 2,
              'timing': 'realtime'}
    measure = Thresholds(min_samples_share=0.0, max_reject_share=1.0, max_stream_gap_s=3600.0)
    out: dict[str, list[dict[str, Any]]] = {'paper': [], scenario: []}
    for _ in range(repeats):
        for name in ('paper', scenario):
            rig = resolve(load_config(None), name, {'common': common})
            res = run_graph(rig, quiet=True, argv=['teleop-ndob', 'bench'],
                            step_timeout_s=20.0, thresholds=measure)
            fig = dict(res.realtime or {})
            fig.setdefault('cpu_pct_per_node', dict(res.cpu_pct) or None)
            fig['verdict'] = res.verdict.status if res.verdict is not None else None
            if fig.get('tracking_rms_rad') is None and res.metrics:
                fig['tracking_rms_rad'] = res.metrics.get('tracking_rms_rad')
            out[name].append(fig)
    return out
