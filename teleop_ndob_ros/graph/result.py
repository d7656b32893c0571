"""What one run did (:class:`RunResult`), its exit status and JSON, and how the
``run`` command prints it (:func:`print_result`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .verdict import DEGRADED, EXIT_DEGRADED, FAILED, Verdict

#: exit status of the run command per outcome.
EXIT_OK, EXIT_FAILED = 0, 1


@dataclass
class RunResult:
    """What one run did.

    :param ok: the run completed (lockstep: every step; realtime: the whole duration).
    :param error: why it did not, naming the node where one is to blame.
    :param failed_node: the node that died or did not answer.
    :param interrupted: ``'SIGINT'`` / ``'SIGTERM'`` when stopped by a signal.
    :param steps: lockstep: steps completed (commands received); realtime: commands received.
    :param wall_s: wall time from the first ``/clock`` to the end of stepping (s).
    :param sim_s: sim time covered (s).
    :param steps_per_s: ``steps / wall_s``.
    :param real_time_factor: ``sim_s / wall_s``.
    :param metrics: the metrics object (keys of ``simulate --json``), from the bag, by the
        ``analyse`` callback of :class:`~.options.RunOptions` (None without one).
    :param realtime: realtime figures (:func:`realtime_figures`), else None.
    :param node_exit_codes: per node process: its return code (negative: killed by that
        signal), None while it ran in the runner's process.
    :param node_pids: per node process.
    :param bag_path: the bag (None when it was a temporary one, deleted).
    :param detect_s: time from a child's death to the runner noticing it (s, upper bound:
        the child's exit was seen within one poll).
    :param recorder_wait_s: lockstep: wall time stepping paused for the recorder to catch up
        (back-pressure, see :class:`~.coordinator.CoordinatorNode`).
    :param verdict: ok / degraded / failed with its findings (:mod:`.verdict`).
    :param strict: a degraded verdict fails the run (exit 3).
    :param slow_steps: lockstep: steps that waited longer than the step timeout.
    :param traffic: per node, its ``published.<topic>`` / ``received.<topic>`` counts (last
        diagnostics), and per topic under ``recorder`` the messages in the bag.
    """

    ok: bool
    timing: str
    single_process: bool
    slave: str
    master: str
    executor: str
    domain_id: int
    error: str | None = None
    failed_node: str | None = None
    interrupted: str | None = None
    steps: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    steps_per_s: float = 0.0
    real_time_factor: float = 0.0
    metrics: dict[str, Any] | None = None
    metrics_error: str | None = None
    #: what the metrics say is off (the analysis' ``slave_timing_warnings``)
    metric_warnings: list[str] = field(default_factory=list)
    realtime: dict[str, Any] | None = None
    node_exit_codes: dict[str, int | None] = field(default_factory=dict)
    node_pids: dict[str, int] = field(default_factory=dict)
    bag_path: str | None = None
    params_file: str | None = None
    detect_s: float | None = None
    cpu_pct: dict[str, float] = field(default_factory=dict)
    #: realtime with ``cpu_affinity: auto``: each process's CPUs as the kernel had them
    cpu_affinity: dict[str, list[int]] = field(default_factory=dict)
    #: lockstep: the coordinator thread's scheduling while stepping (``batch``, ``normal``,
    #: or why it stayed as it was; ``common.lockstep_sched``); '' in realtime
    lockstep_sched: str = ''
    recorder_wait_s: float = 0.0
    #: nodes whose process exited while the run went on (``allow_restart``)
    restarted: list[str] = field(default_factory=list)
    #: of those, the ones recorded again, with the time from the exit to then (s)
    rejoined: dict[str, float] = field(default_factory=dict)
    verdict: Verdict | None = None
    strict: bool = False
    slow_steps: int = 0
    traffic: dict[str, dict[str, int]] = field(default_factory=dict)
    #: which process hosts which node (:mod:`.layout`)
    layout: str = 'per-node'
    #: realtime: the rate calibration before stepping (:mod:`.calibrate`)
    calibration: dict[str, Any] | None = None
    #: realtime: fail when more than this share of sample periods was missed
    strict_rate: float | None = None

    @property
    def exit_code(self) -> int:
        """The ``run`` command's exit status: 0 ok (or degraded without ``strict``),
        130/143 for SIGINT/SIGTERM, 3 degraded with ``strict``, 1 else."""
        if self.interrupted == 'SIGINT':
            return 130
        if self.interrupted == 'SIGTERM':
            return 143
        if not self.ok:
            return EXIT_FAILED
        if self.verdict is not None and self.verdict.status == FAILED:
            return EXIT_FAILED
        if self.strict and self.verdict is not None and self.verdict.status == DEGRADED:
            return EXIT_DEGRADED
        return EXIT_OK

    def as_json(self) -> dict[str, Any]:
        """The ``run --json`` object: the metrics keys plus the run's own."""
        out: dict[str, Any] = dict(self.metrics or {})
        out.update({
            'ok': self.exit_code == EXIT_OK, 'error': self.error,
            'verdict': self.verdict.as_dict() if self.verdict is not None else None,
            'strict': self.strict, 'slow_steps': self.slow_steps, 'traffic': self.traffic,
            'failed_node': self.failed_node,
            'interrupted': self.interrupted, 'timing': self.timing,
            'single_process': self.single_process, 'layout': self.layout,
            'slave': self.slave,
            'master': self.master, 'executor': self.executor, 'domain_id': self.domain_id,
            'steps': self.steps, 'wall_s': self.wall_s, 'sim_s': self.sim_s,
            'steps_per_s': self.steps_per_s, 'real_time_factor': self.real_time_factor,
            'node_exit_codes': self.node_exit_codes, 'bag': self.bag_path,
            'cpu_pct_per_node': self.cpu_pct, 'cpu_affinity': self.cpu_affinity,
            'lockstep_sched': self.lockstep_sched,
            'recorder_wait_s': self.recorder_wait_s,
            'restarted': self.restarted, 'rejoined': self.rejoined,
        })
        if self.metrics_error:
            out['metrics_error'] = self.metrics_error
        if self.realtime is not None:
            out['realtime'] = self.realtime
        if self.calibration is not None:
            out['calibration'] = self.calibration
        out['strict_rate'] = self.strict_rate
        return out


def print_result(result: RunResult, *, json_out: bool,
                 table: Callable[[Sequence[dict[str, Any]]], str],
                 eprint: Callable[..., None]) -> int:
    """Print the run's outcome (stderr) and metrics (stdout); return the exit status."""
    import json

    if result.error:
        eprint(f'teleop-ndob run: error: {result.error}')
    v = result.verdict
    if v is not None:
        for f in v.findings:
            if f.message != result.error:
                eprint(f'run: {f.severity}: {f.message}')
        if v.status != 'ok' or result.ok:
            strict = ' (--strict: exit 3)' if result.strict and v.status == DEGRADED else ''
            eprint(f'run: verdict {v.status}{strict}')
    if result.ok:
        eprint(f'run: {result.steps} steps in {result.wall_s:.2f} s '
               f'({result.steps_per_s:,.0f} steps/s, {result.real_time_factor:.2f}x real time)')
    if result.realtime is not None and 'achieved_hz' in result.realtime:
        r = result.realtime

        def val(v: Any, fmt: str) -> str:
            return '-' if v is None else format(v, fmt)
        eprint(f"run: realtime {val(r['achieved_hz'], '.1f')} Hz achieved, period p99 "
               f"{val(r['period_p99_us'], '.0f')} us, {val(r['missed_deadlines'], 'd')} missed, "
               f"state->command latency p50 {val(r['latency_p50_us'], '.0f')} us / p99 "
               f"{val(r['latency_p99_us'], '.0f')} us")
    if result.metrics_error:
        eprint(f'run: no metrics: {result.metrics_error}')
    for warning in result.metric_warnings:
        eprint(f'run: warning: {warning}')
    if result.bag_path and any(Path(result.bag_path).glob('*.mcap')):
        eprint(f'run: recorded {result.bag_path}')
    if json_out:
        print(json.dumps(result.as_json(), sort_keys=True, default=str))
    elif result.metrics is not None:
        print(table([result.metrics]))
    return result.exit_code
