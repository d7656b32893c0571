"""A gain sweep: a grid of gain sets run as one batch, written as a CSV, a Markdown table of
per-member metrics and a heat-map of the RMS tracking error (``teleop-ndob sweep``).

:func:`run_sweep` runs the grid (:func:`~teleop_ndob_ros.core.batch.simulate_batch`) and
writes the three files; :mod:`teleop_ndob_ros.cli.sweep` parses the flags and prints.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..params import RigParams

METRIC_COLUMNS = ('tracking_rms_norm_rad', 'tracking_rms_rad', 'tracking_max_rad',
                  'tracking_norm_max_rad', 'estimation_rms', 'estimation_max',
                  'estimation_norm_max')


def sweep_rows(res: Any, coords: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """One flat dict per member: the grid coordinates, validity and the metrics."""
    rows = []
    rms_norm = res.tracking_rms_norm_rad
    for i, (s, g) in enumerate(coords):
        row: dict[str, Any] = {'member': i, 'l_scale': s, 'p_gain': g,
                               'valid': bool(res.valid[i]), 'error': res.errors[i]}
        row['tracking_rms_norm_rad'] = float(rms_norm[i]) if res.valid[i] else None
        for key in METRIC_COLUMNS[1:]:
            v = res.metrics[key][i]
            if np.ndim(v) == 0:
                row[key] = float(v) if res.valid[i] else None
            else:
                for j, x in enumerate(np.asarray(v).tolist(), start=1):
                    row[f'{key}_{j}'] = float(x) if res.valid[i] else None
        rows.append(row)
    return rows


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with path.open('w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: ('' if v is None else v) for k, v in r.items()})


def _cell(text: str) -> str:
    """``text`` whole, as one Markdown table cell: lines joined, ``|`` escaped."""
    return ' '.join(text.split()).replace('|', '\\|')


def markdown_table(rows: list[dict[str, Any]]) -> str:
    n = sum(1 for k in rows[0] if k.startswith('tracking_rms_rad_'))  # joints, any number
    head = (f"| # | L scale s | p gain g | RMS ‖e‖ [rad] | max ‖e‖ [rad] | RMS "
            f"{', '.join(f'e{j}' for j in range(1, n + 1))} [rad] | max ‖e_d‖ [N m] | note |")
    lines = [head, '|' + '---|' * 8]

    def f(v: Any) -> str:
        return '–' if v is None else f'{v:.3e}'

    for r in rows:
        note = '' if r['valid'] else f"invalid: {_cell(str(r['error']))}"
        lines.append(f"| {r['member']} | {r['l_scale']:.4g} | {r['p_gain']:.4g} | "
                     f"{f(r['tracking_rms_norm_rad'])} | {f(r['tracking_norm_max_rad'])} | "
                     f"{', '.join(f(r[f'tracking_rms_rad_{j}']) for j in range(1, n + 1))} | "
                     f"{f(r['estimation_norm_max'])} | {note} |")
    return '\n'.join(lines) + '\n'


def heatmap(grid: np.ndarray, l_scales: list[float], p_gains: list[float], path: Path, *,
            title: str) -> None:
    """Heat-map of ``grid[i, j]`` = RMS ‖e‖ at ``(l_scales[i], p_gains[j])``; NaN = invalid."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    finite = grid[np.isfinite(grid) & (grid > 0)]
    fig, ax = plt.subplots(figsize=(max(6.4, 1.6 + 0.8 * len(p_gains)),
                                    max(4.8, 1.8 + 0.6 * len(l_scales))))
    cmap = plt.get_cmap('viridis').with_extremes(bad='0.75')  # a copy: the registered map stays
    norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if finite.size else None
    im = ax.imshow(np.ma.masked_invalid(grid), origin='lower', aspect='auto', cmap=cmap,
                   norm=norm)
    ax.set_xticks(range(len(p_gains)), [f'{g:.3g}' for g in p_gains])
    ax.set_yticks(range(len(l_scales)), [f'{s:.3g}' for s in l_scales])
    ax.set_xlabel('TTC gain g:  p1 = g I [1/s],  p2 = g I [1/s²]')
    ax.set_ylabel('NDOB gain scale s:  L = s L₀ [-]')
    ax.set_title(title, fontsize=9)
    if len(p_gains) * len(l_scales) <= 144:
        for i in range(len(l_scales)):
            for j in range(len(p_gains)):
                v = grid[i, j]
                text = 'invalid' if not np.isfinite(v) else f'{v:.2g}'
                bright = not np.isfinite(v) or (norm is not None and norm(v) > 0.6)
                ax.text(j, i, text, ha='center', va='center', fontsize=6,
                        color='black' if bright else 'white')
    if norm is not None:
        fig.colorbar(im, ax=ax, label='RMS tracking error ‖e‖ [rad]')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_sweep(rig: RigParams, l_scales: list[float], p_gains: list[float], out: Path, *,
              scenario: str, progress: Callable[[str], None]) -> dict[str, Any]:
    """Run L = s L0 for each s of ``l_scales``, p1 = p2 = g I for each g of ``p_gains`` as one
    batch; write ``out/sweep.csv``, ``sweep.md``, ``sweep_rms.png``; return the summary
    (the ``--json`` object)."""
    from ..core.batch import simulate_batch
    from ..scenario import loop_setup
    from .harness import gain_grid_members, limit_blas_threads

    base = loop_setup(rig)
    members, coords = gain_grid_members(base, l_scales, p_gains)
    limit_blas_threads(1)
    progress(f'{scenario}, {len(members)} members ({len(l_scales)} L scales x '
             f'{len(p_gains)} p gains), {rig.common.duration_s} s at {rig.common.rate_hz} Hz')
    t0 = time.perf_counter()
    res = simulate_batch(members, t_from_s=rig.common.t_from_s)
    total = time.perf_counter() - t0
    n_bad = int(np.count_nonzero(~res.valid))
    progress(f'{res.steps} steps x {int(res.valid.sum())} valid members in '
             f'{res.elapsed_s:.2f} s ({res.scenario_steps_per_s:,.0f} scenario-steps/s); '
             f'{n_bad} invalid')
    rows = sweep_rows(res, coords)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path, png_path = out / 'sweep.csv', out / 'sweep.md', out / 'sweep_rms.png'
    write_csv(rows, csv_path)
    table = markdown_table(rows)
    md_path.write_text(f'# Gain sweep: scenario {scenario}\n\n'
                       f'{rig.common.duration_s} s at {rig.common.rate_hz} Hz, metrics after '
                       f't = {rig.common.t_from_s} s; L = s L0 with L0 = {list(rig.ndob.L)}, '
                       'p1 = p2 = g I.\n\n' + table)
    grid = res.tracking_rms_norm_rad.reshape(len(l_scales), len(p_gains))
    heatmap(grid, l_scales, p_gains, png_path,
            title=f'RMS tracking error, scenario {scenario}\n{rig.common.duration_s:g} s '
                  f'at {rig.common.rate_hz:g} Hz, metrics after t = {rig.common.t_from_s:g} s')
    best = int(np.nanargmin(np.where(res.valid, res.tracking_rms_norm_rad, np.nan))) if (
        res.valid.any()) else None
    return {
        'scenario': scenario, 'duration_s': rig.common.duration_s,
        'rate_hz': rig.common.rate_hz, 't_from_s': rig.common.t_from_s,
        'l_scales': l_scales, 'p_gains': p_gains, 'members': rows,
        'invalid': [r['member'] for r in rows if not r['valid']],
        'best_member': best, 'steps': res.steps, 'elapsed_s': res.elapsed_s,
        'total_s': total, 'scenario_steps_per_s': res.scenario_steps_per_s,
        'files': {'csv': str(csv_path), 'markdown': str(md_path), 'heatmap': str(png_path)},
    }
