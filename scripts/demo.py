"""The demo: the paper's scenario with and without the observer, a comparison table and the
paper's Figures 4-7.

The case with the NDOB runs through the ROS graph in lockstep (by default in the fastest
layout, ``single``: every node a separate rclpy node in one process) and is checked against
the offline simulator step for step. The case without the NDOB comes from the offline
simulator (recorded as a bag the same way): the check above shows that the graph and the
simulator are the same run. ``--graph-both`` runs both cases through the graph. Both bags
and the figures go under ``runs/``.

The graph takes one core (one process, one GIL); what does not need the graph runs beside
it, on the other core, in one worker process: the offline runs (the check's reference and
the case without the NDOB, its bag and metrics), then, once the graph's bag is closed, the
figures (matplotlib already imported there), while this process computes the graph run's
metrics and the check. At the end the demo times a Python loop and projects its own time
onto the issue's slow reference machine (a 10 M-iteration loop in 1.7-1.9 s) by the loop's
wall time, and says when the machine is too busy for that to be more than rough.

Run it through ``./scripts/demo`` (which bootstraps .venv). Options pass through, e.g.
``./scripts/demo --duration 20 --layout per-node --graph-both``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
#: the issue's slow reference machine (issue 12): a 10 M-iteration ``for`` loop, s; the
#: projection uses the slow end of its 1.7-1.9 s
REFERENCE_LOOP_S = 1.9
REFERENCE_LOOP_RANGE = '1.7-1.9 s'
#: the demo's goal on that machine, s
GOAL_S = 120.0
#: below this share of a core for the timed loop, the projection is called rough
BUSY_SHARE = 0.8
_LOOP_N = 2_000_000  # timed, then scaled to 10 M (0.1-0.4 s here)


def loop_seconds(n: int = _LOOP_N) -> tuple[float, float]:
    """Wall and CPU time of a bare ``for`` loop of ``n`` iterations, scaled to 10 M
    iterations, s: the wall time is this machine's Python speed now (its CPU and the share
    of it a process gets), the CPU time its CPU's alone."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        pass
    scale = 10_000_000 / n
    return (time.perf_counter() - t0) * scale, (time.process_time() - c0) * scale


def _case_rig(scenario: str, common: dict[str, Any], use: bool) -> Any:
    from teleop_ndob_ros.config import load_rig

    return load_rig(None, scenario, {'common': common, 'ttc': {'use_observer': use}})


def _offline_work(scenario: str, common: dict[str, Any], cases: list[tuple[bool, str, str]],
                  argv: list[str]) -> dict[str, Any]:
    """The worker's first job: per case ``(use_observer, 'graph'|'offline', bag)``, the
    offline run; for a graph case its arrays for the check (``bag.offline.npz``), for an
    offline case its bag and metrics. Then matplotlib is imported for the figures."""
    import numpy as np

    from teleop_ndob_ros.analysis.metrics import bag_metrics
    from teleop_ndob_ros.analysis.record import record_result
    from teleop_ndob_ros.core.simulation import simulate_discrete
    from teleop_ndob_ros.scenario import loop_setup

    out: dict[str, Any] = {'metrics': {}, 'seconds': {}}
    for use, how, bag in cases:
        t0 = time.perf_counter()
        rig = _case_rig(scenario, common, use)
        res = simulate_discrete(loop_setup(rig))
        if how == 'graph':
            np.savez(f'{bag}.offline.npz', q=res.q, q_m=res.q_m)
        else:
            record_result(res, rig, bag, scenario=scenario, overwrite=True, argv=argv)
            out['metrics'][bag] = dict(bag_metrics(bag))
            out['steps'] = len(res.t) - 1
        out['seconds'][bag] = time.perf_counter() - t0
    t0 = time.perf_counter()
    import matplotlib.figure  # noqa: F401  (warm for _figures_work)

    out['seconds']['matplotlib import'] = time.perf_counter() - t0
    return out


def _figures_work(bags: list[str], out_dir: str) -> tuple[list[str], float, float]:
    """The worker's second job: Figures 4-7 of both bags; (paths, seconds, CPU seconds)."""
    from teleop_ndob_ros.analysis.plots import plot_bags

    t0, c0 = time.perf_counter(), time.process_time()
    paths = plot_bags(bags, out_dir)
    return [str(p) for p in paths], time.perf_counter() - t0, time.process_time() - c0


def _graph_case(rig: Any, args: argparse.Namespace, bag: Path, label: str
                ) -> tuple[dict[str, Any], float] | None:
    """Run the graph; (metrics, steps/s)."""
    from teleop_ndob_ros.analysis.run_metrics import analyse_run
    from teleop_ndob_ros.cli import eprint
    from teleop_ndob_ros.graph.runner import run_graph

    eprint(f'demo: {args.scenario} through the graph in lockstep (layout {args.layout}), '
           f'{label} -> {bag}')
    res = run_graph(rig, scenario=args.scenario, layout=args.layout,
                    record_dir=bag, overwrite=True, argv=sys.argv, analyse=analyse_run)
    if not res.ok or res.metrics is None:
        eprint(f'demo: the run failed: {res.error or res.metrics_error}')
        return None
    eprint(f'demo: {res.steps} steps at {res.steps_per_s:,.0f} steps/s '
           f'(real-time factor {res.real_time_factor:.2f})')
    return dict(res.metrics), float(res.steps_per_s)


def _check(bag: Path) -> float:
    """max |q_graph - q_offline| over both arms, rad (the offline arrays from the worker)."""
    import numpy as np

    from teleop_ndob_ros.bag.reader import read_joint_states

    ref = np.load(f'{bag}.offline.npz')
    try:
        return max(float(np.max(np.abs(read_joint_states(bag, topic).position - ref[key])))
                   for topic, key in (('slave/joint_states', 'q'),
                                      ('master/joint_states', 'q_m')))
    finally:
        ref.close()
        Path(f'{bag}.offline.npz').unlink(missing_ok=True)


def main() -> int:
    from teleop_ndob_ros.graph.layout import LAYOUTS

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--scenario', default='paper')
    ap.add_argument('--duration', type=float, help='run length (s); default: the scenario')
    ap.add_argument('--layout', choices=LAYOUTS, default='single',
                    help='process layout of the graph runs (default single: the fastest)')
    ap.add_argument('--single-process', action='store_const', const='single', dest='layout',
                    help='the same as --layout single')
    ap.add_argument('--graph-both', action='store_true',
                    help='run the case without the NDOB through the graph too')
    ap.add_argument('--out', default=str(ROOT / 'runs'), help='where bags and figures go')
    args = ap.parse_args()
    t_start = time.perf_counter()
    loop_before = loop_seconds()

    from teleop_ndob_ros.cli import eprint, format_metrics_table
    from teleop_ndob_ros.config import load_rig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common: dict[str, Any] = {'duration_s': args.duration} if args.duration else {}
    if args.duration:
        base = load_rig(None, args.scenario)
        if base.common.t_from_s >= args.duration:
            common['t_from_s'] = args.duration / 2
    cases = [(use, 'graph' if use or args.graph_both else 'offline',
              str(out / f'{args.scenario}_{"ndob" if use else "no_ndob"}'))
             for use in (True, False)]
    for use, how, bag in cases:
        if how == 'offline':
            eprint(f'demo: {args.scenario} {"with" if use else "without"} NDOB in the offline '
                   f'simulator -> {bag}, beside the graph in a worker process '
                   '(--graph-both: through the graph too)')
    # spawn: the worker starts clean (no rclpy state copied from this process)
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context('spawn'))
    try:
        offline: Future[dict[str, Any]] = pool.submit(_offline_work, args.scenario, common,
                                                      cases, list(sys.argv))
        rows: list[dict[str, Any]] = []
        did: list[str] = []
        graph_rates: list[float] = []
        t_graph = 0.0
        for use, how, bag in cases:
            label = 'with NDOB' if use else 'without NDOB'
            if how != 'graph':
                rows.append({'label': label})
                continue
            t0 = time.perf_counter()
            got = _graph_case(_case_rig(args.scenario, common, use), args, Path(bag), label)
            if got is None:
                return 1
            t_graph += time.perf_counter() - t0
            m, rate = got
            graph_rates.append(rate)
            rows.append(dict(m, label=label))
            did.append(f'{label}: the graph, lockstep, layout {args.layout} '
                       f'({time.perf_counter() - t0:.0f} s)')
        t0 = time.perf_counter()
        off = offline.result()
        wait_s = time.perf_counter() - t0
        figures: Future[tuple[list[str], float, float]] = pool.submit(
            _figures_work, [b for _u, _h, b in cases], str(out / 'figures'))
        for (_use, how, bag), row in zip(cases, rows):
            if how == 'graph':
                dq = _check(Path(bag))
                eprint(f'demo: graph vs offline simulator ({row["label"]}): max |dq| = '
                       f'{dq:.1e} rad on both arms')
            else:
                row.update(off['metrics'][bag])
                did.append(f'{row["label"]}: the offline simulator, {off["steps"]} steps '
                           f'({off["seconds"][bag]:.0f} s in the worker)')
        paths, fig_s, _fig_cpu = figures.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    print(format_metrics_table(rows))
    ratio = [b / a for a, b in zip(rows[0]['tracking_rms_rad'], rows[1]['tracking_rms_rad'])]
    print('the observer cuts RMS tracking error by ' + ', '.join(f'{r:.0f}x' for r in ratio)
          + ' (joint 1, joint 2)')
    print(f'bags: {", ".join(b for _u, _h, b in cases)}')
    print(f'figures: {", ".join(paths)} ({fig_s:.1f} s in the worker)')
    total = time.perf_counter() - t_start
    print(f'demo: {"; ".join(did)}; the graph waited {wait_s:.1f} s for the worker; '
          f'{total:.0f} s in all')
    _print_projection(total, t_graph, graph_rates, loop_before, loop_seconds())
    return 0


def _verdict(projected: float) -> str:
    return f'{"within" if projected < GOAL_S else "over"} the {GOAL_S:.0f} s goal'


def _print_projection(total: float, t_graph: float, rates: list[float],
                      loop_before: tuple[float, float], loop_after: tuple[float, float]
                      ) -> None:
    """This machine's loop speed and the demo's time scaled to the reference machine by the
    loop's wall time; the loop's CPU time says how busy the machine is (the share of a core
    this process got), and a busy machine makes the projection rough."""
    wall = (loop_before[0] + loop_after[0]) / 2
    cpu = (loop_before[1] + loop_after[1]) / 2
    scale = REFERENCE_LOOP_S / wall
    share = cpu / wall
    print(f'demo: a 10 M-iteration Python loop takes {wall:.2f} s here now ({loop_before[0]:.2f}'
          f' s at the start, {loop_after[0]:.2f} s at the end); the slow reference machine '
          f'(issue 12) {REFERENCE_LOOP_RANGE}: it is {scale:.1f}x slower (at '
          f'{REFERENCE_LOOP_S} s)')
    graph = ', '.join(f'{r:,.0f} steps/s here, about {r / scale:,.0f} there' for r in rates)
    projected = total * scale
    print(f'demo: graph {graph}; the demo {total:.0f} s here ({t_graph:.0f} s of it the '
          f'graph) -> about {projected:.0f} s there, '
          f'{"within" if projected < GOAL_S else "over"} the {GOAL_S:.0f} s goal')
    if share < BUSY_SHARE:
        print(f'demo: this machine is busy (the loop got {share:.0%} of a core): the '
              'projection is rough; run the demo on a quiet machine for the figure')


if __name__ == '__main__':
    sys.exit(main())
