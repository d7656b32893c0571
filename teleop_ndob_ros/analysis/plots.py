"""The paper's Figures 4-7 from recorded runs (``teleop-ndob plot``).

* Fig. 4, disturbance estimation: ``d`` (dotted) and ``d̂`` (solid) per joint, N m;
* Fig. 5, trajectory tracking: master ``q_m`` (dotted, the reference), slave with the
  observer (solid) and without (dashed), rad, unwrapped (the frictionless master keeps
  turning, docs/equations.md);
* Fig. 6, estimation errors ``e_d = d - d̂``, N m (the run with the observer; the run
  without it if that is all there is, dashed);
* Fig. 7, tracking errors ``e = q - q_m``, rad, with (solid) and without (dashed) the observer.

One subplot row per joint, for any number of joints (the paper's two: 8 x 5 in).

Signals come from :func:`teleop_ndob_ros.analysis.align.aligned_run`, so the figures show
exactly the samples the metrics use. Long runs are decimated to a min/max envelope of about
two points per pixel column, which keeps every peak. Uses matplotlib's object API
(:class:`matplotlib.figure.Figure`, Agg canvas): no pyplot, no global backend.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import topics as tp
from ..bag.reader import BagReader
from .align import AlignedRun, aligned_run
from .errors import AnalysisError
from .segments import Gains, Segment, describe, in_window

FORMATS = ('png', 'svg', 'pdf')
#: Title tag of Figures 4 and 6 for a bag without ``slave/disturbance`` (a real slave).
NO_D_TAG = ' (no recorded $d$, a real slave: $\\hat d$ alone)'
FIGSIZE_IN = (8.0, 5.0)
#: Height of each subplot row beyond two joints, in.
ROW_HEIGHT_IN = 1.25
MAX_POINTS = 3000  # per line, after min/max decimation
#: Larger magnitudes cannot be drawn: axis spans and tick steps overflow a float.
MAX_DRAWABLE = 1e150


@dataclass
class Runs:
    """The runs to draw: with and/or without the observer in the loop."""

    with_ndob: AlignedRun | None
    without_ndob: AlignedRun | None

    @property
    def any(self) -> AlignedRun:
        run = self.with_ndob or self.without_ndob
        assert run is not None
        return run


def load_runs(bags: Sequence[str | os.PathLike[str]]) -> Runs:
    """Read one or two bags and tell which ran with the observer (from the run records;
    two bags with the same or no record: the first is "with").

    :raises AnalysisError: for more than two bags.
    """
    if not 1 <= len(bags) <= 2:
        raise AnalysisError(f'expected one or two bags (with and without the NDOB), '
                            f'got {len(bags)}')
    runs = []
    for b in bags:
        with BagReader(b) as reader:
            runs.append(aligned_run(reader))
            check_drawable(runs[-1], reader.path)
    if len(runs) == 1:
        r = runs[0]
        return Runs(r, None) if r.info.rig.ttc.use_observer else Runs(None, r)
    a, b2 = runs
    if not a.info.foreign and not b2.info.foreign and (
            a.info.rig.ttc.use_observer != b2.info.rig.ttc.use_observer):
        return Runs(a, b2) if a.info.rig.ttc.use_observer else Runs(b2, a)
    return Runs(a, b2)


def check_drawable(run: AlignedRun, path: os.PathLike[str] | str) -> None:
    """Refuse signals a figure cannot draw, naming the topic, field, joint and time.

    :raises AnalysisError: for a NaN, an infinity or a magnitude above :data:`MAX_DRAWABLE`.
    """
    c = run.info.rig.common
    signals = [(run.q_m, tp.MASTER_STATE.name, 'position', c.master_joints),
               (run.q, tp.SLAVE_STATE.name, 'position', c.joints),
               (run.d_hat, tp.DISTURBANCE_ESTIMATE.name, 'effort', c.joints)]
    if run.d is not None:
        signals.append((run.d, tp.DISTURBANCE.name, 'effort', c.joints))
    for values, topic, field_name, joints in signals:
        with np.errstate(invalid='ignore'):
            bad = ~np.isfinite(values) | (np.abs(values) > MAX_DRAWABLE)
        if not bad.any():
            continue
        row, col = (int(i) for i in np.argwhere(bad)[0])
        joint = joints[col] if col < len(joints) else f'#{col}'
        raise AnalysisError(
            f'{path}: topic {topic}: {field_name}[{joint}] = {float(values[row, col])!r} at '
            f't = {run.t[row]:.3f} s (sample {int(run.k[row])}; {int(bad.sum())} such '
            f'values); a figure needs finite values of magnitude <= {MAX_DRAWABLE:g}')


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` samples of ``y(t)`` keeping each bucket's min and max."""
    n = len(t)
    if n <= max_points:
        return t, y
    size = int(np.ceil(2 * n / max_points))
    m = n // size
    tb = t[:m * size].reshape(m, size)
    yb = y[:m * size].reshape(m, size)
    lo, hi = np.argmin(yb, axis=1), np.argmax(yb, axis=1)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    rows = np.arange(m)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).reshape(-1)
    yy = np.column_stack([yb[rows, first], yb[rows, second]]).reshape(-1)
    return np.append(tt, t[m * size:]), np.append(yy, y[m * size:])


def gains_text(run: AlignedRun, t_from: float = 0.0) -> str:
    """``L = ..., p1 = ..., p2 = ...`` in force over ``t >= t_from`` (a gain changed live
    shows as ``A → B (t = ...)``, from the bag's ``/parameter_events``)."""
    segs = in_window(run.segments, run.t, t_from) or run.segments[-1:]
    if not segs:  # an AlignedRun built by hand
        rig = run.info.rig
        segs = [Segment(Gains.of(rig), 0, len(run.t), 'run record')]
    return describe(segs, run.t)


def _title(fig_no: int, what: str, runs: Runs, t_from: float, tag: str = '') -> str:
    r = runs.any
    scen = r.info.scenario
    foreign = ' (foreign bag: default gains assumed)' if r.info.foreign else ''
    return f'Fig. {fig_no}  {what}{tag}: {scen}, {gains_text(r, t_from)}{foreign}'


def _mark_changes(axes: Any, runs: Runs, t_from: float) -> None:
    """A thin vertical line where the gains change (a segment starts)."""
    for r in (runs.with_ndob, runs.without_ndob):
        if r is None:
            continue
        for seg in r.segments[1:]:
            if r.t[seg.start] >= t_from:
                for ax in axes:
                    ax.axvline(r.t[seg.start], color='0.5', linestyle='-.', linewidth=0.6)


def _new_figure(dpi: float, n: int) -> tuple[Any, Any]:
    """One subplot row per joint: the paper's 8 x 5 in for two joints, 1.25 in more per
    row beyond (seven rows, a Panda, stay readable at 8 x 9.75 in)."""
    from matplotlib.figure import Figure

    size = FIGSIZE_IN if n <= 2 else (FIGSIZE_IN[0], 1.0 + ROW_HEIGHT_IN * n)
    fig = Figure(figsize=size, dpi=dpi, layout='constrained')
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _joints(runs: Runs) -> int:
    return int(runs.any.q.shape[1])


def _line(ax: Any, t: np.ndarray, y: np.ndarray, t_from: float, **kw: Any) -> None:
    sel = t >= t_from - 1e-12
    tt, yy = decimate(t[sel], y[sel])
    ax.plot(tt, yy, linewidth=1.0, **kw)


def _finish(fig: Any, axes: Any, title: str, ylabels: Sequence[str]) -> None:
    fig.suptitle(title, fontsize=9)
    many = len(axes) > 2  # more rows: smaller labels, one legend (the lines are alike)
    for i, (ax, yl) in enumerate(zip(axes, ylabels)):
        ax.set_ylabel(yl, fontsize=7 if many else 9)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.tick_params(labelsize=7 if many else 8)
        if i == 0 or not many:
            ax.legend(fontsize=7, loc='best', framealpha=0.8)
    axes[-1].set_xlabel('t [s]', fontsize=9)


#: Figure 4's line per observer: label, colour, style.
_OBSERVER_LINES = {'ndob': ('NDOB', 'C0', '-'), 'momentum': ('momentum', 'C1', '--')}


def figure_4(runs: Runs, *, dpi: float, t_from: float) -> Any:
    """Disturbance (dotted) and its estimate (solid), per joint; with both observers in the
    bag (``ndob.observer: both``) each one's estimate (NDOB solid, momentum dashed)."""
    r = runs.with_ndob or runs.any
    fig, axes = _new_figure(dpi, _joints(runs))
    tag = '' if runs.with_ndob else ' (run without NDOB in the loop)'
    own = r.info.rig.ndob.observer
    lines = (r.estimates if len(r.estimates) > 1
             else {own if own in _OBSERVER_LINES else 'ndob': r.d_hat})
    for j, ax in enumerate(axes):
        if r.d is not None:  # None for a real slave: the disturbance is unknown
            _line(ax, r.t, r.d[:, j], t_from, color='k', linestyle=':', label=f'$d_{j + 1}$')
        for name, est in lines.items():
            label, color, style = _OBSERVER_LINES[name]
            _line(ax, r.t, est[:, j], t_from, color=color, linestyle=style,
                  label=f'$\\hat d_{j + 1}$ ({label}){tag}')
    no_d = NO_D_TAG if r.d is None else ''
    _mark_changes(axes, runs, t_from)
    _finish(fig, axes, _title(4, 'Disturbance estimation', runs, t_from, no_d),
            [f'$d_{j + 1}$, $\\hat d_{j + 1}$ [N m]' for j in range(len(axes))])
    return fig


def figure_5(runs: Runs, *, dpi: float, t_from: float) -> Any:
    """Master (dotted), slave with (solid) and without (dashed) the observer, unwrapped."""
    ref = runs.any
    fig, axes = _new_figure(dpi, _joints(runs))
    for j, ax in enumerate(axes):
        _line(ax, ref.t, np.unwrap(ref.q_m[:, j]), t_from, color='k', linestyle=':',
              label=f'master $q_{{m,{j + 1}}}$')
        if runs.with_ndob is not None:
            r = runs.with_ndob
            _line(ax, r.t, np.unwrap(r.q[:, j]), t_from, color='C0', linestyle='-',
                  label=f'slave $q_{j + 1}$ with NDOB')
        if runs.without_ndob is not None:
            r = runs.without_ndob
            _line(ax, r.t, np.unwrap(r.q[:, j]), t_from, color='C3', linestyle='--',
                  label=f'slave $q_{j + 1}$ without NDOB')
    _mark_changes(axes, runs, t_from)
    _finish(fig, axes, _title(5, 'Trajectory tracking', runs, t_from),
            [f'$q_{j + 1}$ [rad] (unwrapped)' for j in range(len(axes))])
    return fig


def figure_6(runs: Runs, *, dpi: float, t_from: float) -> Any:
    """Estimation errors ``e_d = d - d̂``; without a recorded ``d`` (a real slave) ``e_d`` is
    unknown and ``d̂`` is drawn alone, as the title says."""
    fig, axes = _new_figure(dpi, _joints(runs))
    r = runs.with_ndob or runs.any
    tag = '' if runs.with_ndob is not None else ' (NDOB not in the loop)'
    style = dict(color='C0', linestyle='-') if runs.with_ndob is not None else dict(
        color='C3', linestyle='--')
    for j, ax in enumerate(axes):
        if r.d is None:
            _line(ax, r.t, r.d_hat[:, j], t_from, **style, label=f'$\\hat d_{j + 1}${tag}')
        else:
            _line(ax, r.t, r.d[:, j] - r.d_hat[:, j], t_from, **style,
                  label=f'$e_{{d_{j + 1}}}${tag or " with NDOB"}')
    _mark_changes(axes, runs, t_from)
    if r.d is None:
        _finish(fig, axes, _title(6, 'Estimation errors unknown', runs, t_from,
                                  NO_D_TAG),
                [f'$\\hat d_{j + 1}$ [N m]' for j in range(len(axes))])
    else:
        _finish(fig, axes, _title(6, 'Estimation errors', runs, t_from),
                [f'$e_{{d_{j + 1}}} = d_{j + 1} - \\hat d_{j + 1}$ [N m]'
                 for j in range(len(axes))])
    return fig


def figure_7(runs: Runs, *, dpi: float, t_from: float) -> Any:
    """Tracking errors ``e = q - q_m`` with (solid) and without (dashed) the observer."""
    fig, axes = _new_figure(dpi, _joints(runs))
    for j, ax in enumerate(axes):
        if runs.without_ndob is not None:
            r = runs.without_ndob
            _line(ax, r.t, r.q[:, j] - r.q_m[:, j], t_from, color='C3', linestyle='--',
                  label=f'$e_{j + 1}$ without NDOB')
        if runs.with_ndob is not None:
            r = runs.with_ndob
            _line(ax, r.t, r.q[:, j] - r.q_m[:, j], t_from, color='C0', linestyle='-',
                  label=f'$e_{j + 1}$ with NDOB')
    _mark_changes(axes, runs, t_from)
    _finish(fig, axes, _title(7, 'Tracking errors', runs, t_from),
            [f'$e_{j + 1} = q_{j + 1} - q_{{m,{j + 1}}}$ [rad]' for j in range(len(axes))])
    return fig


FIGURES = {4: figure_4, 5: figure_5, 6: figure_6, 7: figure_7}


def plot_figures(runs: Runs, out_dir: str | os.PathLike[str], *, fmt: str = 'png',
                 dpi: float = 100.0, t_from_s: float | None = None) -> list[Path]:
    """Write ``fig4.<fmt>`` … ``fig7.<fmt>`` to ``out_dir``; returns the paths.

    :raises AnalysisError: for an unknown format.
    """
    if fmt not in FORMATS:
        raise AnalysisError(f'--format {fmt!r}: expected one of {", ".join(FORMATS)}')
    if not dpi > 0:
        raise AnalysisError(f'--dpi {dpi}: expected > 0')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_from = 0.0 if t_from_s is None else float(t_from_s)
    if t_from > runs.any.t[-1]:
        raise AnalysisError(f'--t-from {t_from}: after the last sample ({runs.any.t[-1]} s)')
    paths = []
    # Fixed metadata keeps the files byte-stable across runs (no creation date).
    meta: dict[str, Any] = {'png': {'Software': None}, 'svg': {'Date': None},
                            'pdf': {'CreationDate': None}}[fmt]
    for no, make in FIGURES.items():
        fig = make(runs, dpi=dpi, t_from=t_from)
        path = out / f'fig{no}.{fmt}'
        fig.savefig(path, format=fmt, dpi=dpi, metadata=meta)
        paths.append(path)
    return paths


def plot_bags(bags: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str], *,
              fmt: str = 'png', dpi: float = 100.0, t_from_s: float | None = None
              ) -> list[Path]:
    """:func:`load_runs` then :func:`plot_figures`."""
    return plot_figures(load_runs(bags), out_dir, fmt=fmt, dpi=dpi, t_from_s=t_from_s)
