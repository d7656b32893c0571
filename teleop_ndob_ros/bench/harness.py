"""``teleop-ndob bench``: every performance figure of the rig, measured in one run.

:func:`run_bench` returns one JSON-able object with a fixed set of keys
(:data:`BENCH_KEYS`); a part that is not available (the graph runner not installed, no
ROS) or fails records ``null`` for its figures and a line in ``errors``, so the object
always has every key. ``quick=True`` shortens every measurement (the whole run takes well
under a minute) but keeps every key.

Benchmark figures on a shared 2-core machine are noisy (absolute figures vary by up to 4x
with the machine and its load): every absolute figure has beside it a baseline measured in
the same run and the ratio (:mod:`.baselines`):

* ``offline_speedup_vs_naive``: the core loop / a naive numpy loop of the same equations;
* ``rclpy_roundtrip_us``: a bare two-process ping-pong, same executor and QoS;
* ``lockstep_efficiency``: per layout, lockstep steps/s / a bare chain of the same hops
  with no work per hop; beside it both CPU times per step and ``cpu_bound``, the ratio the
  rig's CPU per step allows on this machine's cores;
* ``realtime_bare``: per realtime rate, the bare realtime graph (the rig's timers, topics,
  QoS and processes in the default realtime layout, no work per hop; :mod:`.bare_realtime`)
  beside the rig's figures at that rate: what rclpy and the machine miss before any work;
* ``max_rate_hz``: per layout, the highest realtime rate with at most 0.1 % of periods
  missed (a short search) and its ratio to the round-trip rate;
* ``recorder_vs_raw_mcap``: the recorder's loss-free msg/s / the bare mcap writer's;
* ``recorder_vs_bare_subscriber``: the recorder's loss-free msg/s / a bare rclpy subscriber's
  (its take path, no writing) on the same publisher, and their CPU per message: the
  middleware's ceiling for any rclpy recorder;
* ``metrics_vs_anyreader``: ``metrics`` on a 60 s bag / rosbags' AnyReader deserialising it
  (CPU seconds; the wall times beside).

``machine.load_avg`` says how busy the machine was. CPU-time rates (``*_cpu``) are less
sensitive to other processes. The Markdown report is :mod:`.report`.

Longer than 400 lines because it is the one place that runs every part of the bench in
order and assembles its fixed set of keys: the measurements it delegates (:mod:`.baselines`,
:mod:`.urdf`, :mod:`.observers`, :mod:`.net`, :mod:`.ratios`) each need their setup, their
error line and their place in the object here, and splitting that sequence would spread
one run's order over several files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.batch import BatchResult, simulate_batch
from ..core.blas import one_blas_thread
from ..core.robot import TwoLinkArm
from ..core.simulation import LoopSetup, simulate_discrete

#: Top-level keys of the bench object; each is always present.
BENCH_KEYS = ('offline_steps_per_s', 'offline_steps_per_s_cpu', 'offline_naive_steps_per_s',
              'offline_naive_steps_per_s_cpu', 'offline_speedup_vs_naive',
              'sweep_scenario_steps_per_s', 'sweep_scenario_steps_per_s_cpu',
              'lockstep_steps_per_s', 'realtime', 'recorder_msgs_per_s', 'metrics_60s_bag_s',
              'offline_urdf_steps_per_s', 'urdf_kernel_us_per_step', 'urdf_overhead_ratio',
              'urdf', 'observers', 'rclpy_roundtrip_us', 'lockstep_efficiency',
              'max_rate_hz', 'realtime_bare', 'recorder_vs_raw_mcap',
              'recorder_vs_bare_subscriber', 'recorder_rungs', 'metrics_vs_anyreader',
              'machine', 'settings', 'errors')
SWEEP_SIZES = (1, 100, 1000)
REALTIME_RATES_HZ = (500, 1000, 2000)
REALTIME_KEYS = ('achieved_hz', 'period_p99_us', 'missed_pct', 'latency_p50_us',
                 'latency_p99_us', 'cpu_pct_per_node', 'tracking_rms_rad', 'recorder_lost',
                 'verdict')
#: the process layouts (teleop_ndob_ros/graph/layout.py)
LOCKSTEP_LAYOUTS = ('per-node', 'sides', 'single')
#: the runner's executor (the node processes always use the EventsExecutor); the
#: SingleThreadedExecutor was 6x slower in the single layout and is no longer measured
LOCKSTEP_EXECUTORS = ('events',)
#: the realtime rates the max-rate search may try (Hz), and its goal (missed share)
RATE_LADDER_HZ = (125, 250, 500, 750, 1000, 1500, 2000, 3000)
MAX_MISSED_SHARE = 0.001
#: a max-rate run lasts at least this many periods: 0.1 % of them is then 3 periods, so one
#: stall is not yet a failed rung (3 s at 125 Hz were 375 periods: one missed period was
#: 0.27 %, and no rung below 1 kHz could pass with a single one)
MAX_RATE_MIN_PERIODS = 3000


# -- environment --------------------------------------------------------------------------
def limit_blas_threads(n: int = 1) -> int:
    """Every BLAS loaded now (numpy's and scipy's OpenBLAS: ``scipy.linalg`` is imported
    first so that its library is among them) at ``n`` threads for the rest of the process
    (threadpoolctl); returns how many libraries were set. Why: ``core/blas.py``."""
    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS)
    from threadpoolctl import threadpool_info, threadpool_limits

    threadpool_limits(limits=n, user_api='blas')
    return sum(1 for lib in threadpool_info() if lib.get('user_api') == 'blas')


def machine_info() -> dict[str, Any]:
    """Cores, CPU model, load and the library versions the figures depend on."""
    model = platform.processor() or None
    with contextlib.suppress(OSError):
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    load = None
    with contextlib.suppress(OSError):
        load = [round(x, 2) for x in os.getloadavg()]
    import scipy

    return {'cores': os.cpu_count(), 'cpu_model': model, 'load_avg': load,
            'python': platform.python_version(), 'numpy': np.__version__,
            'scipy': scipy.__version__,
            'openblas_coretype': os.environ.get('OPENBLAS_CORETYPE')}


def paper_loop_setup(duration_s: float, *, scenario: str = 'paper',
                     config: str | None = None) -> tuple[Any, LoopSetup]:
    """The resolved rig and its offline :class:`LoopSetup` for ``duration_s``."""
    from ..config import load_config, resolve
    from ..scenario import loop_setup

    common: dict[str, Any] = {'duration_s': duration_s}
    rig0 = resolve(load_config(config), scenario, {})
    if rig0.common.t_from_s >= duration_s:
        common['t_from_s'] = duration_s / 2
    rig = resolve(load_config(config), scenario, {'common': common})
    return rig, loop_setup(rig)


# -- the naive baseline ---------------------------------------------------------------------
class NaiveLoop:
    """BENCHMARK BASELINE ONLY -- not used by anything but ``teleop-ndob bench``.

    The same sampled loop as :func:`~teleop_ndob_ros.core.simulation.simulate_discrete`
    written the straightforward numpy way (a 2x2 ``np.array`` per call, ``np.linalg.solve``,
    ``@`` products, ``np.concatenate`` per RK4 stage): the reference that
    ``offline_speedup_vs_naive`` is measured against. Its own copy of (38)-(43), (15) and
    (20) exists only so the baseline is independent of the core; ``test_bench`` checks it
    agrees with the core to 1e-9. Paper arms only (no friction, no gravity).
    """

    def __init__(self, setup: LoopSetup) -> None:
        from scipy.linalg import expm

        for name in ('master', 'slave', 'ndob_model', 'ttc_model'):
            arm = getattr(setup, name)
            if not isinstance(arm, TwoLinkArm) or arm.params.gravity_mps2 != 0.0 or any(
                    arm.params.friction_Nms_per_rad):
                raise ValueError(f'NaiveLoop: {name} must be a frictionless, gravity-free '
                                 'TwoLinkArm')
        self.setup = setup
        self.h = setup.grid.h_s
        n = 2
        L = np.asarray(setup.L, dtype=float)
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n] = -L * self.h
        block[:n, n:] = np.eye(n) * self.h
        E = expm(block)
        self.Phi, self.Gamma = E[:n, :n], E[:n, n:]
        self.L = L
        self.p1 = np.asarray(setup.p1, dtype=float)
        self.p2 = np.asarray(setup.p2, dtype=float)

    @staticmethod
    def _consts(arm: Any) -> tuple[float, float, float]:
        p = arm.params
        m = p.payload_kg
        a11 = p.J1_kgm2 + p.m1_kg * p.l1_m**2 / 4 + (p.m2_kg + m) * p.l1_m**2
        a22 = p.J2_kgm2 + p.m2_kg * p.l2_m**2 / 4 + m * p.l2_m**2
        return a11, a22, (p.m2_kg / 2 + m) * p.l1_m * p.l2_m

    def M(self, arm: Any, q: np.ndarray) -> np.ndarray:
        a11, a22, h = self._consts(arm)
        c = h * np.cos(q[1] - q[0])
        return np.array([[a11, c], [c, a22]])

    def C(self, arm: Any, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _, _, h = self._consts(arm)
        s = h * np.sin(q[1] - q[0])
        return np.array([-s * qd[1] ** 2, s * qd[0] ** 2])

    def Mdot_qd(self, arm: Any, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _, _, h = self._consts(arm)
        k = -h * np.sin(q[1] - q[0]) * (qd[1] - qd[0])
        return np.array([k * qd[1], k * qd[0]])

    def fd(self, arm: Any, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self.M(arm, q), tau - self.C(arm, q, qd))

    def J(self, arm: Any, q: np.ndarray) -> np.ndarray:
        p = arm.params
        return np.array([[-p.l1_m * np.sin(q[0]), -p.l2_m * np.sin(q[1])],
                         [p.l1_m * np.cos(q[0]), p.l2_m * np.cos(q[1])]])

    def _rk4(self, f: Callable[[float, np.ndarray], np.ndarray], t: float, x: np.ndarray,
             h: float) -> np.ndarray:
        k1 = f(t, x)
        k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
        k4 = f(t + h, x + h * k3)
        return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def run(self) -> dict[str, np.ndarray]:
        """The loop; returns ``t, q_m, q, tau, d_hat`` sampled at every ``t_k``."""
        s = self.setup
        h = self.h
        N = s.steps
        master, slave = s.master, s.slave
        xm = np.concatenate([s.q0_master, s.qd0_master]).astype(float)
        xs = np.concatenate([s.q0_slave, s.qd0_slave]).astype(float)
        out = {k: np.full((N + 1, 2), np.nan) for k in ('q_m', 'q', 'tau', 'd_hat')}
        t_all = s.grid.times()
        pending = [np.zeros(2)] * s.delay_steps
        lim_s = s.slave_torque_limit_Nm
        lim_c = s.ttc_torque_limit_Nm
        force = s.human_force.value(0.0)
        delta = u0_prev = np.zeros(2)
        tau_applied = np.zeros(2)
        for k in range(N + 1):
            t = float(t_all[k])
            if k > 0:
                f0, force = force, s.human_force.value(t)
                slope = (force - f0) / h
                t0 = float(t_all[k - 1])

                def fm(ts: float, x: np.ndarray, f0: np.ndarray = f0, slope: np.ndarray = slope,
                       t0: float = t0) -> np.ndarray:
                    u = f0 + slope * (ts - t0)
                    tau = self.J(master, x[:2]).T @ u
                    return np.concatenate([x[2:], self.fd(master, x[:2], x[2:], tau)])

                xm = self._rk4(fm, t0, xm, h)
            qm, qdm = xm[:2], xm[2:]
            qdd_m = self.fd(master, qm, qdm, self.J(master, qm).T @ force)
            q, qd = xs[:2].copy(), xs[2:].copy()
            # NDOB (10), (13), (15), discretised with Φ, Γ
            p = self.L @ (self.M(s.ndob_model, q) @ qd)
            u0 = self.L @ (self.C(s.ndob_model, q, qd) - p - self.Mdot_qd(s.ndob_model, q, qd))
            if k == 0:
                delta = -p
            else:
                delta = self.Phi @ delta + self.Gamma @ (0.5 * (u0_prev + u0)
                                                         - self.L @ tau_applied)
            u0_prev = u0
            d_hat = delta + p
            # TTC (20)
            v = qdd_m - self.p1 @ (qd - qdm) - self.p2 @ (q - qm)
            tau = self.C(s.ttc_model, q, qd) + self.M(s.ttc_model, q) @ v
            if s.use_observer:
                tau = tau - d_hat
            if lim_c is not None:
                tau = np.clip(tau, -lim_c, lim_c)
            out['q_m'][k], out['q'][k], out['tau'][k], out['d_hat'][k] = qm, q, tau, d_hat
            if k == N:
                break
            pending.append(tau)
            tau_applied = pending.pop(0)
            if lim_s is not None:
                tau_applied = np.clip(tau_applied, -lim_s, lim_s)

            def fs(ts: float, x: np.ndarray, u: np.ndarray = tau_applied) -> np.ndarray:
                return np.concatenate([x[2:], self.fd(slave, x[:2], x[2:],
                                                      u + s.disturbance.value(ts))])

            xs = self._rk4(fs, t, xs, h)
        out['t'] = t_all
        return out


# -- offline single run ---------------------------------------------------------------------
def _timed(fn: Callable[[], Any]) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def measure_offline(duration_s: float, naive_duration_s: float, repeats: int = 2
                    ) -> dict[str, float]:
    """Single-run steps/s of the core loop and of the naive baseline, interleaved in this
    process (best of ``repeats``), wall and CPU."""
    _, core_setup = paper_loop_setup(duration_s)
    _, naive_setup = paper_loop_setup(naive_duration_s)
    best = {'core_w': math.inf, 'core_c': math.inf, 'naive_w': math.inf, 'naive_c': math.inf}
    with one_blas_thread():  # the baseline under the core's BLAS setting (core/blas.py)
        for _ in range(repeats):
            w, c = _timed(lambda: simulate_discrete(core_setup))
            best['core_w'], best['core_c'] = min(best['core_w'], w), min(best['core_c'], c)
            w, c = _timed(lambda: NaiveLoop(naive_setup).run())
            best['naive_w'], best['naive_c'] = min(best['naive_w'], w), min(best['naive_c'], c)
    core_n, naive_n = core_setup.steps, naive_setup.steps
    out = {'offline_steps_per_s': core_n / best['core_w'],
           'offline_steps_per_s_cpu': core_n / max(best['core_c'], 1e-9),
           'offline_naive_steps_per_s': naive_n / best['naive_w'],
           'offline_naive_steps_per_s_cpu': naive_n / max(best['naive_c'], 1e-9)}
    out['offline_speedup_vs_naive'] = (out['offline_steps_per_s_cpu']
                                       / out['offline_naive_steps_per_s_cpu'])
    return out


# -- sweeps -----------------------------------------------------------------------------------
def gain_grid_members(base: LoopSetup, l_scales: Iterable[float], p_gains: Iterable[float]
                      ) -> tuple[list[LoopSetup], list[tuple[float, float]]]:
    """One member per ``(s, g)``: ``L = s L_base``, ``p1 = p2 = g I``; rows vary ``s``."""
    n = base.slave.n
    L0 = np.asarray(base.L, dtype=float)
    members, coords = [], []
    gains = [float(g) for g in p_gains]
    for s in l_scales:
        for g in gains:
            members.append(dataclasses.replace(base, L=float(s) * L0,
                                               p1=float(g) * np.eye(n), p2=float(g) * np.eye(n)))
            coords.append((float(s), float(g)))
    return members, coords


def measure_sweep(sizes: Sequence[int], duration_s: float) -> tuple[dict[str, float | None],
                                                                     dict[str, float | None]]:
    """Scenario-steps/s (wall, CPU of the loop) of a gain sweep of each batch size."""
    _, base = paper_loop_setup(duration_s)
    wall: dict[str, float | None] = {}
    cpu: dict[str, float | None] = {}
    for B in sizes:
        side = max(1, int(math.ceil(math.sqrt(B))))
        s = np.geomspace(0.25, 4.0, side)
        g = np.geomspace(2.0, 40.0, side)
        members, _ = gain_grid_members(base, s, g)
        res: BatchResult = simulate_batch(members[:B], t_from_s=min(duration_s / 2, 1.0))
        wall[str(B)] = res.scenario_steps_per_s
        cpu_s = float(res.meta.get('cpu_s', 0.0))
        cpu[str(B)] = (np.count_nonzero(res.valid) * res.steps / cpu_s) if cpu_s > 0 else None
    return wall, cpu


# -- the ROS graph ----------------------------------------------------------------------------
def _run_graph(*, timing: str, duration_s: float, rate_hz: float, layout: str | None,
               executor: str) -> Any:
    """One paper-scenario run of :func:`teleop_ndob_ros.graph.runner.run_graph`."""
    from ..analysis.run_metrics import analyse_run
    from ..config import load_config, resolve
    from ..graph.runner import run_graph

    common: dict[str, Any] = {'duration_s': duration_s, 'rate_hz': rate_hz,
                              't_from_s': duration_s / 2}
    rig = resolve(load_config(None), 'paper', {'common': common})
    # A longer first-step allowance than the runner's default: on a loaded 2-core machine
    # five freshly started node processes can take more than 5 s to answer step 0.
    # A realtime run that misses periods is what the bench measures, not a failed run: the
    # verdict's share limits are off here (a dead node or a lost sample still fails it).
    from ..graph.verdict import Thresholds

    measure = Thresholds(min_samples_share=0.0, max_reject_share=1.0, max_stream_gap_s=3600.0)
    res = run_graph(rig, timing=timing, layout=layout, executor=executor,
                    quiet=True, argv=['teleop-ndob', 'bench'], step_timeout_s=20.0,
                    thresholds=measure, analyse=analyse_run)
    if not res.ok and not _measured(res):
        raise RuntimeError(res.error or 'the run did not complete')
    return res


def _measured(res: Any) -> bool:
    """A realtime run that ran to its end but failed its verdict (periods missed, commands
    short, samples lost): at that rate this machine does not keep up, which is what the
    bench measures (``verdict`` and ``recorder_lost`` beside the timing). A run that did not
    run (a node died, the graph never came up) is no measurement."""
    v = res.verdict
    return (res.timing == 'realtime' and bool(res.realtime) and v is not None
            and not any(f.cause == 'run_error' for f in v.findings))


def measure_lockstep(duration_s: float, errors: list[str], deadline: float,
                     cpu_us: dict[str, float] | None = None
                     ) -> dict[str, dict[str, float | None]]:
    """Lockstep steps/s of the paper graph at 1 kHz, per layout and executor.

    :param cpu_us: if given, gets per layout the CPU time of every process of the events
        executor's run (nodes and runner) per step, in us."""
    out: dict[str, dict[str, float | None]] = {
        lay: dict.fromkeys(LOCKSTEP_EXECUTORS) for lay in LOCKSTEP_LAYOUTS}
    for lay in LOCKSTEP_LAYOUTS:
        for ex in LOCKSTEP_EXECUTORS:
            if time.monotonic() > deadline:
                errors.append(f'lockstep {lay}/{ex}: skipped, out of time budget')
                continue
            try:
                res = _run_graph(timing='lockstep', duration_s=duration_s, rate_hz=1000.0,
                                 layout=lay, executor=ex)
                out[lay][ex] = float(res.steps_per_s)
                if cpu_us is not None and ex == 'events' and res.steps_per_s > 0:
                    cpu_us[lay] = sum(res.cpu_pct.values()) / 100.0 / res.steps_per_s * 1e6
            except Exception as exc:
                errors.append(f'lockstep {lay}/{ex}: {type(exc).__name__}: {exc}')
    return out


def measure_realtime(duration_s: float, errors: list[str],
                     deadline: float) -> dict[str, dict[str, Any]]:
    """Realtime timing figures of the paper graph (the default realtime layout) per rate."""
    out: dict[str, dict[str, Any]] = {str(r): dict.fromkeys(REALTIME_KEYS)
                                      for r in REALTIME_RATES_HZ}
    for r in REALTIME_RATES_HZ:
        if time.monotonic() > deadline:
            errors.append(f'realtime {r} Hz: skipped, out of time budget')
            continue
        try:
            for attempt in range(2):  # a 1 s run on a loaded machine may miss a figure
                res = _run_graph(timing='realtime', duration_s=duration_s, rate_hz=float(r),
                                 layout=None, executor='events')
                figures = dict(res.realtime or {})
                if 'error' in figures:
                    raise RuntimeError(figures['error'])
                figures.setdefault('cpu_pct_per_node', dict(res.cpu_pct) or None)
                figures['verdict'] = res.verdict.status if res.verdict is not None else None
                if figures.get('tracking_rms_rad') is None and res.metrics:
                    figures['tracking_rms_rad'] = res.metrics.get('tracking_rms_rad')
                out[str(r)] = {key: figures.get(key) for key in REALTIME_KEYS}
                missing = [k for k in REALTIME_KEYS if out[str(r)][k] is None]
                if not missing or attempt or time.monotonic() > deadline - 8.0:
                    break
            if missing:
                errors.append(f'realtime {r} Hz: run_graph did not report {missing}'
                              + (f' ({res.metrics_error})' if res.metrics_error else ''))
        except Exception as exc:
            errors.append(f'realtime {r} Hz: {type(exc).__name__}: {exc}')
    return out


#: the realtime figures set beside the bare graph's (``realtime_bare``)
BARE_KEYS = ('achieved_hz', 'missed_pct', 'latency_p50_us', 'latency_p99_us')


def measure_realtime_bare(rig: dict[str, dict[str, Any]], st: BenchSettings,
                          errors: list[str], deadline: float) -> dict[str, dict[str, Any]]:
    """Per rate of ``st.bare_rates_hz``, for ``st.realtime_s``: the bare realtime graph in
    the default realtime layout (:func:`.bare_realtime.measure_bare_realtime`), each figure
    of :data:`BARE_KEYS` as ``[rig, bare]``, and the CPU (cores) of both with their ratio."""
    from ..graph.layout import REALTIME_DEFAULT
    from .bare_realtime import measure_bare_realtime
    from .ratios import ratio

    out: dict[str, dict[str, Any]] = {}
    for r in st.bare_rates_hz:
        if time.monotonic() > deadline:
            errors.append(f'realtime_bare {r} Hz: skipped, out of time budget')
            continue
        try:
            bare = measure_bare_realtime(REALTIME_DEFAULT, float(r), st.realtime_s)
        except Exception as exc:
            errors.append(f'realtime_bare {r} Hz: {type(exc).__name__}: {exc}')
            continue
        mine = rig.get(str(r)) or {}
        cores = [sum((fig.get('cpu_pct_per_node') or {}).values()) / 100.0 or None
                 for fig in (mine, bare)]
        out[str(r)] = {'layout': REALTIME_DEFAULT,
                       **{k: [mine.get(k), bare.get(k)] for k in BARE_KEYS},
                       'cpu_cores': cores, 'cpu_ratio': ratio(*cores),
                       'bare_cpu_pct_per_node': bare.get('cpu_pct_per_node')}
    return out


def measure_max_rates(st: BenchSettings, roundtrip: dict[str, float] | None,
                      lockstep: dict[str, dict[str, float | None]],
                      errors: list[str], deadline: float) -> dict[str, dict[str, Any]]:
    """Per layout: the highest realtime rate with at most :data:`MAX_MISSED_SHARE` of the
    periods missed (:func:`.ratios.max_rate`), its ratio to the two-process round-trip
    rate, its share of the layout's lockstep steps/s (``realtime_share_of_lockstep``) and the
    lockstep steps/s times the in-process hop cost (``lockstep_steps_per_hop``): the
    constants of :mod:`teleop_ndob_ros.graph.calibrate`. Each rung runs
    ``max(max_rate_s, MAX_RATE_MIN_PERIODS / rate)`` seconds (``durations_s``)."""
    from .ratios import max_rate, ratio

    out: dict[str, dict[str, Any]] = {}
    if st.max_rate_s <= 0:
        errors.append('max_rate_hz: skipped in a quick bench')
        return out
    rt_us = (roundtrip or {}).get('rclpy_roundtrip_us')
    hop_us = (roundtrip or {}).get('calibration_hop_us')
    rt_hz = 1e6 / rt_us if rt_us else None

    def run(layout: str, rate: float) -> dict[str, Any]:
        try:
            res = _run_graph(timing='realtime', rate_hz=rate, layout=layout, executor='events',
                             duration_s=max(st.max_rate_s, MAX_RATE_MIN_PERIODS / rate))
        except Exception as exc:
            errors.append(f'max_rate_hz {layout} {rate:g} Hz: {type(exc).__name__}: {exc}')
            return {}
        return dict(res.realtime or {})
    for lay in st.ratio_layouts:
        if time.monotonic() > deadline:
            errors.append(f'max_rate_hz {lay}: skipped, out of time budget')
            continue
        found = max_rate(lay, run, RATE_LADDER_HZ, MAX_MISSED_SHARE, deadline)
        found['durations_s'] = {r: max(st.max_rate_s, MAX_RATE_MIN_PERIODS / float(r))
                                for r in found['tried']}
        hz = found['max_rate_hz']
        found['roundtrip_rate_hz'] = rt_hz
        found['ratio_to_roundtrip'] = ratio(hz, rt_hz)
        steps = (lockstep.get(lay) or {}).get('events')
        found['lockstep_steps_per_hop'] = steps * hop_us * 1e-6 if steps and hop_us else None
        found['realtime_share_of_lockstep'] = ratio(hz, steps)
        out[lay] = found
    return out


# -- recorder and bag analysis ----------------------------------------------------------------
def _source_root() -> Path:
    return Path(__file__).resolve().parent.parent.parent


def measure_recorder(rates: Sequence[float], seconds: float, timeout_s: float
                     ) -> dict[str, Any]:
    """The RecorderNode and a bare subscriber (its take path, no writing) on the same
    publisher, at each rate in turn (scripts/bench_recorder.py, in a subprocess): the
    highest total msg/s each received with no loss, and the median CPU per message of each
    (us, the whole process: load-independent where msg/s is not); ``rungs``: per rate asked,
    ``[recorder, bare subscriber]`` of the rate published, the messages lost and the CPU per
    message."""
    script = _source_root() / 'scripts' / 'bench_recorder.py'
    if not script.is_file():
        raise FileNotFoundError(f'{script}: recorder benchmark not found')
    code = ('import json, runpy, sys; m = runpy.run_path(sys.argv[1]); s = float(sys.argv[2]); '
            'print(json.dumps([[m["run_rate"](float(r), s), m["run_bare"](float(r), s)] '
            'for r in sys.argv[3:]]))')
    proc = subprocess.run([sys.executable, '-c', code, str(script), str(seconds),
                           *(str(r) for r in rates)], capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ['no output'])[-1]
        raise RuntimeError(f'bench_recorder exited {proc.returncode}: {tail}')
    runs = json.loads(proc.stdout.strip().splitlines()[-1])
    rec = [r for r, _b in runs]
    bare = [b for _r, b in runs]
    ok = [r['recorded_rate'] for r in rec if r['lost'] == 0 and r['in_bag'] == r['published']]
    bare_ok = [b['received_rate'] for b in bare
               if b['lost'] == 0 and b['received'] == b['published']]
    return {'recorder_msgs_per_s': float(max(ok)) if ok else None,
            'bare_subscriber_msgs_per_s': float(max(bare_ok)) if bare_ok else None,
            'recorder_cpu_us_per_msg': float(np.median([r['cpu_us_per_msg'] for r in rec])),
            'bare_subscriber_cpu_us_per_msg': float(np.median([b['cpu_us_per_msg']
                                                              for b in bare])),
            'publisher_msgs_per_s': float(max(x['publish_rate'] for x in rec + bare)),
            'lost': {f'{r:g}': [x['lost'], b['lost']] for r, (x, b) in zip(rates, runs)},
            'rungs': {f'{r:g}': {'published_msgs_per_s': [x['publish_rate'], b['publish_rate']],
                                 'lost': [x['lost'], b['lost']],
                                 'cpu_us_per_msg': [x['cpu_us_per_msg'], b['cpu_us_per_msg']]}
                      for r, (x, b) in zip(rates, runs)}}


# -- the whole bench --------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """Durations of each measurement (s of simulated or wall time)."""

    offline_s: float
    naive_s: float
    sweep_s: float
    lockstep_s: float
    realtime_s: float
    recorder_s: float
    recorder_rates: tuple[float, ...]
    bag_s: float
    budget_s: float
    repeats: int = 2
    roundtrip_s: float = 1.0
    bare_chain_steps: int = 3000
    max_rate_s: float = 3.0
    #: layouts whose max_rate_hz is searched and whose bare chain is measured
    ratio_layouts: tuple[str, ...] = LOCKSTEP_LAYOUTS
    raw_mcap_messages: int = 100_000
    #: the recorder ladder also tries the goal rate of ``recorder_vs_raw_mcap``, one rung
    #: below it and one above, from the same run's bare mcap writer
    #: (:func:`.ratios.recorder_ladder`)
    recorder_to_goal: bool = True
    #: the rates of ``realtime_bare`` (Hz)
    bare_rates_hz: tuple[float, ...] = REALTIME_RATES_HZ


FULL = BenchSettings(offline_s=20.0, naive_s=5.0, sweep_s=3.0, lockstep_s=10.0,
                     realtime_s=10.0, recorder_s=3.0, recorder_rates=(10000, 20000, 40000),
                     bag_s=60.0, budget_s=1800.0)
QUICK = BenchSettings(offline_s=2.0, naive_s=0.5, sweep_s=0.3, lockstep_s=0.5, realtime_s=1.0,
                      recorder_s=0.5, recorder_rates=(10000,), bag_s=60.0, budget_s=52.0,
                      repeats=1, roundtrip_s=0.3, bare_chain_steps=300, max_rate_s=0.0,
                      ratio_layouts=('single',), raw_mcap_messages=10_000,
                      recorder_to_goal=False,
                      bare_rates_hz=(1000,))


@contextlib.contextmanager
def _part(name: str, errors: list[str]) -> Iterator[None]:
    try:
        yield
    except Exception as exc:
        errors.append(f'{name}: {type(exc).__name__}: {exc}')


def run_bench(*, quick: bool = False, progress: Callable[[str], None] | None = None
              ) -> dict[str, Any]:
    """Measure everything; see the module docstring. Never raises for a failed part."""
    st = QUICK if quick else FULL
    say = progress or (lambda _msg: None)
    t_start = time.monotonic()
    deadline = t_start + st.budget_s
    limit_blas_threads(1)
    errors: list[str] = []
    result: dict[str, Any] = dict.fromkeys(BENCH_KEYS)
    result['errors'] = errors
    result['machine'] = machine_info()
    result['settings'] = {**dataclasses.asdict(st), 'quick': quick}
    result['sweep_scenario_steps_per_s'] = dict.fromkeys(str(b) for b in SWEEP_SIZES)
    result['sweep_scenario_steps_per_s_cpu'] = dict.fromkeys(str(b) for b in SWEEP_SIZES)
    result['lockstep_steps_per_s'] = {lay: dict.fromkeys(LOCKSTEP_EXECUTORS)
                                      for lay in LOCKSTEP_LAYOUTS}
    result['realtime'] = {str(r): dict.fromkeys(REALTIME_KEYS) for r in REALTIME_RATES_HZ}
    result['lockstep_efficiency'] = {}
    result['max_rate_hz'] = {}

    say('offline single run vs naive baseline')
    with _part('offline', errors):
        result.update(measure_offline(st.offline_s, st.naive_s, st.repeats))
    say('offline URDF arm (ur5_payload) beside its Pinocchio kernel')
    with _part('offline_urdf', errors):
        from .urdf import measure_offline_urdf

        urdf = measure_offline_urdf(st.offline_s / 4, repeats=2000 if quick else 20000)
        result['urdf'] = urdf
        for key in ('offline_urdf_steps_per_s', 'urdf_kernel_us_per_step',
                    'urdf_overhead_ratio'):
            result[key] = urdf[key]
    say('observers per step (NDOB, momentum, both) beside the loop step')
    with _part('observers', errors):
        from .observers import measure_observers

        result['observers'] = measure_observers(paper_loop_setup(st.offline_s / 4)[1],
                                                repeats=2 if quick else 5)
    with _part('observers_urdf', errors):  # Cᵀq̇ from Pinocchio's Coriolis matrix
        from .observers import measure_observers

        ur5 = paper_loop_setup(st.offline_s / 20, scenario='ur5_payload')[1]
        (result['observers'] or {})['urdf'] = measure_observers(ur5, repeats=2 if quick else 5)
    say('batched sweeps')
    with _part('sweep', errors):
        wall, cpu = measure_sweep(SWEEP_SIZES, st.sweep_s)
        result['sweep_scenario_steps_per_s'] = wall
        result['sweep_scenario_steps_per_s_cpu'] = cpu
    say('bag metrics beside rosbags AnyReader')
    with _part('metrics_60s_bag_s', errors):
        from .ratios import metrics_vs_anyreader

        result['metrics_vs_anyreader'] = mva = metrics_vs_anyreader(*paper_loop_setup(st.bag_s))
        result['metrics_60s_bag_s'] = mva['metrics_s']
    graph_ok = True
    try:
        import teleop_ndob_ros.graph.runner  # noqa: F401
    except Exception as exc:
        graph_ok = False
        errors.append(f'graph: teleop_ndob_ros.graph.runner is not available '
                      f'({type(exc).__name__}: {exc}); lockstep and realtime figures are null')
    lockstep_cpu_us: dict[str, float] = {}
    if graph_ok:
        say('lockstep graph')
        with _part('lockstep', errors):
            result['lockstep_steps_per_s'] = measure_lockstep(st.lockstep_s, errors, deadline,
                                                              lockstep_cpu_us)
        say('realtime graph')
        with _part('realtime', errors):
            result['realtime'] = measure_realtime(st.realtime_s, errors, deadline)
        say('bare realtime graph (no work per hop)')
        with _part('realtime_bare', errors):
            result['realtime_bare'] = measure_realtime_bare(result['realtime'], st, errors,
                                                            deadline)
        say('rclpy round trip (two processes)')
        with _part('rclpy_roundtrip_us', errors):
            from .baselines import measure_roundtrip

            result['rclpy_roundtrip_us'] = measure_roundtrip(st.roundtrip_s)
        say('bare chains')
        with _part('lockstep_efficiency', errors):
            from .ratios import lockstep_efficiency

            result['lockstep_efficiency'] = lockstep_efficiency(
                st.ratio_layouts, result['lockstep_steps_per_s'], st.bare_chain_steps, errors,
                deadline, lockstep_cpu_us)
        say('max realtime rate per layout')
        with _part('max_rate_hz', errors):
            result['max_rate_hz'] = measure_max_rates(st, result.get('rclpy_roundtrip_us'),
                                                      result['lockstep_steps_per_s'], errors,
                                                      deadline)
    say('bare mcap writer, then the recorder up to the goal rate')
    from .ratios import (
        measure_raw_mcap,
        recorder_ladder,
        recorder_vs_bare_subscriber,
        recorder_vs_raw_mcap,
    )
    raw: dict[str, float] = {}
    with _part('raw_mcap', errors):
        raw = measure_raw_mcap(st.raw_mcap_messages)
    rates = recorder_ladder(st.recorder_rates, raw.get('raw_mcap_msgs_per_s')
                            if st.recorder_to_goal else None)
    rec: dict[str, Any] | None = None
    with _part('recorder_msgs_per_s', errors):
        left = deadline - time.monotonic()
        if left < 4.0:
            raise TimeoutError('skipped, out of time budget')
        rec = measure_recorder(rates, st.recorder_s, timeout_s=min(left + 6.0, 600.0))
        result['recorder_msgs_per_s'] = rec['recorder_msgs_per_s']
        result['recorder_rungs'] = rec['rungs']
        if rec['recorder_msgs_per_s'] is None:
            errors.append(f'recorder_msgs_per_s: the recorder dropped messages at every rate '
                          f'tried {list(rates)} (lost, recorder and bare '
                          f'subscriber: {rec["lost"]})')
    with _part('recorder_vs_raw_mcap', errors):
        result['recorder_vs_raw_mcap'] = recorder_vs_raw_mcap(rec, raw)
        result['recorder_vs_bare_subscriber'] = recorder_vs_bare_subscriber(rec or {}, raw)
    result['bench_elapsed_s'] = time.monotonic() - t_start
    return result


__all__ = ['BENCH_KEYS', 'NaiveLoop', 'gain_grid_members', 'limit_blas_threads',
           'machine_info', 'measure_offline', 'measure_sweep', 'run_bench']
