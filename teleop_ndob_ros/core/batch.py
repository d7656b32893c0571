"""Batched offline runs: many closed loops at once, vectorised over a leading batch axis B.

:func:`simulate_batch` runs the *same* loop as :func:`~.simulation.simulate_discrete`
(:func:`~.simulation.run_loop`) with the per-member quantities as arrays of shape ``(B,)``
per component (see :mod:`.linalg`): observer gains ``L`` ``(B, n, n)``, tracking gains
``p1``, ``p2`` ``(B, n, n)``, profile coefficients and initial states ``(B, n)``. Every
operation is the elementwise one of the single run, so each member equals its own
``simulate_discrete`` run bit for bit (``test_batch`` checks it to 1e-12). What all members
share stays a float: with one human force and one master (a gain sweep) the master is
integrated once for the whole batch.

Metrics are accumulated while the loop runs (sums and maxima after ``t_from_s``), so a
sweep of 1000 members over 60 s at 1 kHz needs O(B) memory, not the GBs that storing
``(B, steps, n)`` signals would take. ``record=True`` keeps full per-member
:class:`~.simulation.SimResult` s for short runs and tests.

Members whose gains fail validation (``-L`` or ``A`` of (22) not Hurwitz) are not run;
members that diverge are stopped being trusted at the step where they left the envelope.
Both are reported in :attr:`BatchResult.errors`, never raised.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .batch_members import (
    MEMBER_FIELDS,
    BatchError,
    batched_array,
    check_members,
    member_values,
    members_from_arrays,
    stack_profiles,
)
from .blas import with_one_blas_thread
from .errors import CoreError
from .grid import SampleGrid
from .limits import JointLimitError
from .linalg import Vec
from .ndob import NonlinearDisturbanceObserver
from .plant import SimulatedArm
from .simulation import LoopSetup, SimResult, make_controller, make_observer, run_loop
from .validation import FloatArray

__all__ = ['MEMBER_FIELDS', 'BatchError', 'BatchResult', 'members_from_arrays', 'simulate_batch',
           'stack_profiles']

#: Metric names of :func:`~.metrics.error_metrics`, with their per-member shapes.
PER_JOINT = ('tracking_rms_rad', 'tracking_max_rad', 'estimation_rms', 'estimation_max')
PER_MEMBER = ('tracking_norm_max_rad', 'estimation_norm_max')


@dataclass
class BatchResult:
    """Per-member metrics of a batch run, the same quantities as
    :func:`~.metrics.error_metrics`, as arrays over the batch (NaN for invalid members).

    :ivar valid: ``(B,)`` bool, the member ran and stayed inside its envelope.
    :ivar errors: ``B`` entries, None or why the member is invalid.
    :ivar metrics: name -> ``(B, n)`` (per joint) or ``(B,)`` array.
    :ivar steps: periods per member; ``samples``: samples after ``t_from_s``.
    :ivar elapsed_s: wall time of the loop; ``results``: per-member SimResults if recorded.
    """

    size: int
    valid: np.ndarray
    errors: list[str | None]
    metrics: dict[str, np.ndarray]
    t_from_s: float
    samples: int
    steps: int
    elapsed_s: float
    results: list[SimResult | None] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def scenario_steps_per_s(self) -> float:
        """Member-periods simulated per second of wall time (valid members only)."""
        return float(np.count_nonzero(self.valid) * self.steps / max(self.elapsed_s, 1e-12))

    @property
    def tracking_rms_norm_rad(self) -> np.ndarray:
        """``sqrt(mean ‖e‖²)`` per member, rad: the RMS of the tracking-error norm."""
        rms = self.metrics['tracking_rms_rad']
        return np.sqrt(np.sum(rms * rms, axis=-1))

    def member_metrics(self, i: int) -> dict[str, Any] | None:
        """Member ``i``'s metrics in the layout of :func:`~.metrics.error_metrics`; None if
        it is invalid."""
        if not self.valid[i]:
            return None
        out: dict[str, Any] = {'samples': self.samples}
        for k in PER_JOINT:
            out[k] = self.metrics[k][i].tolist()
        for k in PER_MEMBER:
            out[k] = float(self.metrics[k][i])
        return out


# -- running it ---------------------------------------------------------------------------
def _max(a: Any, b: Any) -> Any:
    if isinstance(a, float) and isinstance(b, float):
        return a if a >= b else b
    return np.maximum(a, b)


class _MetricSink:
    """Accumulates the metrics of :func:`~.metrics.error_metrics` for every member (and
    optionally every sample), in component form like the loop: Python floats while the
    members agree (and for a batch of one), ``(B,)`` arrays otherwise. Marks members that
    leave their envelope."""

    def __init__(self, B: int, n: int, grid: SampleGrid, t_from_s: float,
                 max_state_norm: float, record: bool) -> None:
        self.B, self.n = B, n
        steps = grid.steps
        # Sample k is in the metrics window from k_from on: t_k >= t_from_s - 1e-12.
        self.k_from = next((k for k in range(steps + 1)
                            if grid.t_of(k) >= t_from_s - 1e-12), steps + 1)
        self.samples = steps + 1 - self.k_from
        self.e2: list[Any] = [0.0] * n
        self.e_max: list[Any] = [0.0] * n
        self.ed2: list[Any] = [0.0] * n
        self.ed_max: list[Any] = [0.0] * n
        self.e_norm_max: Any = 0.0
        self.ed_norm_max: Any = 0.0
        self.diverged_at = np.full(B, -1, dtype=int)
        self.t_diverged = np.full(B, np.nan)
        self.limit = max_state_norm
        self.rows: list[list[FloatArray]] | None = [] if record else None
        self.applied_rows: list[list[FloatArray]] | None = [] if record else None

    def _b(self, c: Any) -> FloatArray:
        return np.broadcast_to(np.asarray(c, dtype=float), (self.B,))

    def sample(self, k: int, t: float, x_m: Vec, qdd_m: Vec, force: Vec, x: Vec, tau: Vec,
               d: Vec, d_hat: Vec) -> None:
        if self.rows is not None:
            self.rows.append([self._b(c) for c in (*x_m, *qdd_m, *force, *x, *tau, *d,
                                                   *d_hat)])
        if k < self.k_from:
            return
        en2: Any = 0.0
        edn2: Any = 0.0
        e2, ed2, e_max, ed_max = self.e2, self.ed2, self.e_max, self.ed_max
        for j in range(self.n):
            e = x[j] - x_m[j]
            ed = d[j] - d_hat[j]
            e_sq = e * e
            ed_sq = ed * ed
            e2[j] = e2[j] + e_sq
            ed2[j] = ed2[j] + ed_sq
            e_max[j] = _max(e_max[j], abs(e))
            ed_max[j] = _max(ed_max[j], abs(ed))
            en2 = en2 + e_sq
            edn2 = edn2 + ed_sq
        self.e_norm_max = _max(self.e_norm_max, en2 ** 0.5)
        self.ed_norm_max = _max(self.ed_norm_max, edn2 ** 0.5)

    def applied(self, k: int, tau_applied: Vec) -> None:
        if self.applied_rows is not None:
            self.applied_rows.append([self._b(c) for c in tau_applied])

    def check(self, k: int, t: float, x_m: Vec, x: Vec) -> None:
        lim = self.limit
        if all(isinstance(c, float) for c in x):
            # NaN fails every comparison: one test covers "finite" and "inside the envelope"
            if all(abs(c) <= lim for c in x) and np.isfinite(sum(x_m)):
                return
            ok: Any = np.zeros(self.B, dtype=bool)
        else:
            ok = np.isfinite(self._b(sum(x_m)))  # any NaN or inf in the master's state
            for c in x:
                ok &= np.abs(c) <= lim
            if ok.all():
                return
        new = ~ok & (self.diverged_at < 0)
        if np.any(new):
            self.diverged_at[new] = k
            self.t_diverged[new] = t

    def per_member(self, acc: Any) -> FloatArray:
        """An accumulator as ``(B,)``."""
        return np.array(self._b(acc))


@with_one_blas_thread
def simulate_batch(setups: LoopSetup | Sequence[LoopSetup], *, t_from_s: float = 0.0,
                   record: bool = False, **member_arrays: Any) -> BatchResult:
    """Run a batch of closed loops at once; member ``i`` equals
    ``simulate_discrete(member i)``.

    :param setups: the members as LoopSetups (equal in every field but
        :data:`MEMBER_FIELDS`), or one base setup with per-member arrays in
        ``member_arrays`` (see :func:`members_from_arrays`: ``L``, ``p1``, ``p2``
        ``(B, n, n)``, ``q0_slave`` … ``(B, n)``, ``disturbance``/``human_force``
        sequences of profiles).
    :param t_from_s: metrics skip the samples before this time, s.
    :param record: also keep every member's full :class:`SimResult` (memory O(B steps)).
    :return: per-member metrics; invalid members are reported in ``errors``.
    """
    if isinstance(setups, LoopSetup):
        members = members_from_arrays(setups, **member_arrays)
    else:
        if member_arrays:
            raise BatchError('give per-member arrays with one base LoopSetup, not a list')
        members = list(setups)
    if not members:
        raise BatchError('a batch needs at least one member')
    if len(members) > 1 and getattr(members[0].slave, 'loops_over_batch', False):
        # A model that loops over a batch itself (a URDF arm: one Pinocchio call per member)
        # is about twice as fast member by member, where the loop runs on floats.
        return _concat([simulate_batch([m], t_from_s=t_from_s, record=record)
                        for m in members])
    values = member_values(members)
    base = members[0]
    n = base.slave.n
    B = len(members)
    errors = check_members(members, n)
    run_idx = [i for i, e in enumerate(errors) if e is None]
    steps = base.steps
    sink = _MetricSink(len(run_idx), n, base.grid, t_from_s, base.max_state_norm, record)
    elapsed = cpu = 0.0
    limit_error: str | None = None
    if run_idx:
        pick = {k: [v[i] for i in run_idx] for k, v in values.items()}
        arrays: dict[str, Any] = {k: batched_array(pick[k], k) for k in MEMBER_FIELDS
                  if k not in ('human_force', 'disturbance')}
        batched = dataclasses.replace(
            base, human_force=stack_profiles(pick['human_force']),
            disturbance=stack_profiles(pick['disturbance']), **arrays)
        master = SimulatedArm(batched.master, batched.q0_master, batched.qd0_master,
                              substeps=batched.substeps_master, input_kind='tip_force')
        slave = SimulatedArm(batched.slave, batched.q0_slave, batched.qd0_slave,
                             substeps=batched.substeps_slave, disturbance=batched.disturbance)
        observer = make_observer(batched)
        if not isinstance(observer, NonlinearDisturbanceObserver) or batched.feedback:
            raise CoreError('a batch runs the NDOB alone and no force feedback: the momentum '
                            "observer and the bilateral loop are one-run (observer='ndob', "
                            'feedback=None expected)')
        controller = make_controller(batched)
        t0, c0 = time.perf_counter(), time.process_time()
        with np.errstate(all='ignore'):  # a diverging member may overflow; it is reported
            try:
                run_loop(batched, master, slave, observer, controller, sink)
            except JointLimitError as exc:  # a URDF arm's joint limit (one member: see top)
                limit_error = str(exc)
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    valid = np.zeros(B, dtype=bool)
    metrics: dict[str, np.ndarray] = {k: np.full((B, n), np.nan) for k in PER_JOINT}
    metrics.update({k: np.full(B, np.nan) for k in PER_MEMBER})
    samples = max(sink.samples, 1)
    acc = {name: np.array([sink.per_member(c) for c in getattr(sink, name)])
           for name in ('e2', 'e_max', 'ed2', 'ed_max')}  # (n, B)
    acc['e_norm_max'] = sink.per_member(sink.e_norm_max)
    acc['ed_norm_max'] = sink.per_member(sink.ed_norm_max)
    for r, i in enumerate(run_idx):
        if limit_error is not None:
            errors[i] = limit_error
            continue
        if sink.diverged_at[r] >= 0:
            errors[i] = (f'the state left its envelope (|x| <= {base.max_state_norm}) at '
                         f't = {sink.t_diverged[r]:.6f} s')
            continue
        if sink.samples == 0:
            errors[i] = f't_from_s = {t_from_s} is after the last sample'
            continue
        valid[i] = True
        metrics['tracking_rms_rad'][i] = np.sqrt(acc['e2'][:, r] / samples)
        metrics['tracking_max_rad'][i] = acc['e_max'][:, r]
        metrics['estimation_rms'][i] = np.sqrt(acc['ed2'][:, r] / samples)
        metrics['estimation_max'][i] = acc['ed_max'][:, r]
        metrics['tracking_norm_max_rad'][i] = acc['e_norm_max'][r]
        metrics['estimation_norm_max'][i] = acc['ed_norm_max'][r]
    results = _results(sink, run_idx, B, n, base) if record else None
    return BatchResult(size=B, valid=valid, errors=errors, metrics=metrics, t_from_s=t_from_s,
                       samples=sink.samples, steps=steps, elapsed_s=elapsed, results=results,
                       meta={'rate_hz': base.rate_hz, 'duration_s': base.duration_s,
                             'run': len(run_idx), 'cpu_s': cpu})


def _concat(parts: list[BatchResult]) -> BatchResult:
    """One :class:`BatchResult` of batches run one after the other (members in order)."""
    first = parts[0]
    results = None if first.results is None else [r for p in parts for r in p.results or []]
    return BatchResult(
        size=sum(p.size for p in parts), valid=np.concatenate([p.valid for p in parts]),
        errors=[e for p in parts for e in p.errors],
        metrics={k: np.concatenate([p.metrics[k] for p in parts]) for k in first.metrics},
        t_from_s=first.t_from_s, samples=first.samples, steps=first.steps,
        elapsed_s=sum(p.elapsed_s for p in parts), results=results,
        meta={**first.meta, 'run': sum(int(p.meta.get('run', 0)) for p in parts),
              'cpu_s': sum(float(p.meta.get('cpu_s', 0.0)) for p in parts),
              'member_by_member': True})


def _results(sink: _MetricSink, run_idx: list[int], B: int, n: int,
             base: LoopSetup) -> list[SimResult | None]:
    assert sink.rows is not None and sink.applied_rows is not None
    out: list[SimResult | None] = [None] * B
    if not run_idx or not sink.rows:
        return out
    rows = np.array(sink.rows)  # (samples, columns, members)
    applied = np.array(sink.applied_rows) if sink.applied_rows else np.zeros((0, n, len(run_idx)))
    t = base.grid.times()[:rows.shape[0]]
    for r, i in enumerate(run_idx):
        out[i] = SimResult.from_rows(t, rows[:, :, r], applied[:, :, r], n,
                                     {'mode': 'batch', 'member': i})
    return out
