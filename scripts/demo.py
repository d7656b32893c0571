"""The demo: the paper's scenario with and without the observer, a comparison table and the
paper's Figures 4-7.

Both cases run in the offline simulator for the scenario's whole length (60 s at 1 kHz),
recorded as bags the same way the graph records them; the table and the figures come from
those bags. The ROS graph runs the case with the NDOB in lockstep (by default in the fastest
layout, ``single``: every node a separate rclpy node in one process) for the first
``--graph-seconds`` of the same run (default 10 s, 10,001 samples: the start-up transient
of the paper's Figures 4-7), recorded into its own bag, and is checked against the offline
run sample for sample over that window: the offline simulator is causal (a run's first
10 s do not depend on its length), so equal samples there mean the table's column is what
the graph gives. ``--graph-seconds 60`` (or more) puts the whole case through the graph;
``--graph-both`` puts the case without the NDOB through it too.

The graph takes one core (one process, one GIL); what does not need the graph runs beside
it, on the other core, in one worker process: the offline runs, their bags and metrics, and
the figures (all from the offline bags, so nothing waits for the graph). At the end the
demo projects its own time onto the issue's slow reference machine by its own workload (the
paper rig's offline steps/s here against that machine's bench figure, 11,966), and beside
it by a bare Python loop (that machine's 10 M iterations in 1.7-1.9 s, an upper estimate);
it says when the machine is too busy for either to be more than rough.

Run it through ``./scripts/demo`` (which bootstraps .venv). Options pass through, e.g.
``./scripts/demo --graph-seconds 60 --layout per-node --graph-both``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
# Before numpy and scipy load their OpenBLAS (in this process, which runs the graph, and in
# the spawned worker, which inherits it): one thread, as the teleop-ndob command does
# (teleop_ndob_ros/core/blas.py).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
#: the issue's slow reference machine (issue 12): a 10 M-iteration ``for`` loop, s; the
#: projection uses the slow end of its 1.7-1.9 s
REFERENCE_LOOP_S = 1.9
REFERENCE_LOOP_RANGE = '1.7-1.9 s'
#: the same machine's ``teleop-ndob bench`` offline figure (issue 12: 11,966 steps/s, the
#: paper rig's offline loop, wall): the projection's workload-based scale
REFERENCE_OFFLINE_STEPS_PER_S = 11_966.0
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


def offline_steps_per_s(duration_s: float = 1.0, repeats: int = 3) -> float:
    """The paper rig's offline loop, steps/s (wall, best of ``repeats``), as ``teleop-ndob
    bench`` measures ``offline_steps_per_s``: this machine's speed on the demo's own
    workload, beside the reference machine's figure."""
    from teleop_ndob_ros.bench.harness import paper_loop_setup
    from teleop_ndob_ros.core.simulation import simulate_discrete

    _, setup = paper_loop_setup(duration_s)
    best = float('inf')
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_discrete(setup)
        best = min(best, time.perf_counter() - t0)
    return setup.steps / best


def _case_rig(scenario: str, common: dict[str, Any], use: bool) -> Any:
    from teleop_ndob_ros.config import load_rig

    return load_rig(None, scenario, {'common': common, 'ttc': {'use_observer': use}})


def _offline_work(scenario: str, common: dict[str, Any], cases: list[tuple[bool, str, str]],
                  checks: dict[bool, str], argv: list[str], figures_dir: str
                  ) -> dict[str, Any]:
    """The worker: per case ``(use_observer, 'graph'|'offline', bag)`` the offline run of
    the whole scenario; an offline case is recorded as ``bag`` with its metrics; where
    ``checks`` names the case, its arrays are saved there for the graph's check. Then, when
    both cases are offline bags, Figures 4-7 from them."""
    import numpy as np

    from teleop_ndob_ros.analysis.metrics import bag_metrics
    from teleop_ndob_ros.analysis.record import record_result
    from teleop_ndob_ros.core.simulation import simulate_discrete
    from teleop_ndob_ros.scenario import loop_setup

    out: dict[str, Any] = {'metrics': {}, 'seconds': {}, 'paths': []}
    for use, how, bag in cases:
        t0 = time.perf_counter()
        rig = _case_rig(scenario, common, use)
        res = simulate_discrete(loop_setup(rig))
        if use in checks:
            np.savez(checks[use], q=res.q, q_m=res.q_m)
        if how == 'offline':
            record_result(res, rig, bag, scenario=scenario, overwrite=True, argv=argv)
            out['metrics'][bag] = dict(bag_metrics(bag))
            out['steps'] = len(res.t) - 1
        out['seconds'][bag] = time.perf_counter() - t0
    if all(how == 'offline' for _u, how, _b in cases):
        out['paths'], out['seconds']['figures'], _cpu = _figures_work(
            [b for _u, _h, b in cases], figures_dir)
    else:  # a case's bag is the graph's: drawn once it is closed
        t0 = time.perf_counter()
        import matplotlib.figure  # noqa: F401  (warm for _figures_work)

        out['seconds']['matplotlib import'] = time.perf_counter() - t0
    return out


def _figures_work(bags: list[str], out_dir: str) -> tuple[list[str], float, float]:
    """Figures 4-7 of both bags; (paths, seconds, CPU seconds)."""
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
           f'{label}, {rig.common.duration_s:g} s -> {bag}')
    res = run_graph(rig, scenario=args.scenario, layout=args.layout,
                    record_dir=bag, overwrite=True, argv=sys.argv, analyse=analyse_run)
    if not res.ok or res.metrics is None:
        eprint(f'demo: the run failed: {res.error or res.metrics_error}')
        return None
    eprint(f'demo: {res.steps} steps at {res.steps_per_s:,.0f} steps/s '
           f'(real-time factor {res.real_time_factor:.2f})')
    return dict(res.metrics), float(res.steps_per_s)


def _check(bag: Path, reference: str) -> tuple[float, int]:
    """(max |q_graph - q_offline| over both arms in rad, samples compared): the graph's
    samples against the offline run's first ones (``reference``, from the worker)."""
    import numpy as np

    from teleop_ndob_ros.bag.reader import read_joint_states

    ref = np.load(reference)
    try:
        worst, n = 0.0, 0
        for topic, key in (('slave/joint_states', 'q'), ('master/joint_states', 'q_m')):
            got = read_joint_states(bag, topic).position
            n = len(got)
            worst = max(worst, float(np.max(np.abs(got - ref[key][:n]))))
        return worst, n
    finally:
        ref.close()
        Path(reference).unlink(missing_ok=True)


def main() -> int:
    from teleop_ndob_ros.graph.layout import LAYOUTS

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--scenario', default='paper')
    ap.add_argument('--duration', type=float, help='run length (s); default: the scenario')
    ap.add_argument('--graph-seconds', type=float, default=10.0,
                    help='how much of the case with the NDOB runs through the graph (s, '
                         'default 10); the length of the scenario or more: all of it')
    ap.add_argument('--layout', choices=LAYOUTS, default='single',
                    help='process layout of the graph runs (default single: the fastest)')
    ap.add_argument('--single-process', action='store_const', const='single', dest='layout',
                    help='the same as --layout single')
    ap.add_argument('--graph-both', action='store_true',
                    help='run the case without the NDOB through the graph too')
    ap.add_argument('--out', default=str(ROOT / 'runs'), help='where bags and figures go')
    args = ap.parse_args()
    if not args.graph_seconds > 0:
        ap.error(f'--graph-seconds {args.graph_seconds:g}: expected more than 0 s')
    t_start = time.perf_counter()
    loop_before = loop_seconds()

    from teleop_ndob_ros.cli import eprint, format_metrics_table
    from teleop_ndob_ros.config import load_rig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_rig(None, args.scenario)
    duration = args.duration or base.common.duration_s
    common: dict[str, Any] = {'duration_s': duration}
    if base.common.t_from_s >= duration:
        common['t_from_s'] = duration / 2
    whole = args.graph_seconds >= duration  # the graph runs the case itself
    window = min(args.graph_seconds, duration)
    graph_common = dict(common, duration_s=window,
                        t_from_s=min(common.get('t_from_s', base.common.t_from_s), window / 2))
    name = f'{args.scenario}_{{}}'
    cases = [(use, 'graph' if whole and (use or args.graph_both) else 'offline',
              str(out / name.format('ndob' if use else 'no_ndob'))) for use in (True, False)]
    graphs = [(use, str(out / name.format(('ndob' if use else 'no_ndob')
                                          + ('' if whole else '_graph'))))
              for use in (True, False) if use or args.graph_both]
    checks = {use: f'{bag}.offline.npz' for use, bag in graphs}
    for use, how, bag in cases:
        if how == 'offline':
            eprint(f'demo: {args.scenario} {"with" if use else "without"} NDOB in the offline '
                   f'simulator, {duration:g} s -> {bag}, in a worker process beside the graph')
    # spawn: the worker starts clean (no rclpy state copied from this process)
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context('spawn'))
    try:
        offline: Future[dict[str, Any]] = pool.submit(
            _offline_work, args.scenario, common, cases, checks, list(sys.argv),
            str(out / 'figures'))
        rows: dict[bool, dict[str, Any]] = {
            use: {'label': 'with NDOB' if use else 'without NDOB'} for use in (True, False)}
        did: list[str] = []
        graph_rates: list[float] = []
        t_graph = 0.0
        for use, bag in graphs:
            label = rows[use]['label']
            t0 = time.perf_counter()
            got = _graph_case(_case_rig(args.scenario, graph_common if not whole else common,
                                        use), args, Path(bag), label)
            if got is None:
                return 1
            t_graph += time.perf_counter() - t0
            m, rate = got
            graph_rates.append(rate)
            if whole:
                rows[use].update(m)
            did.append(f'{label}: the graph, lockstep, layout {args.layout}, {window:g} s '
                       f'({time.perf_counter() - t0:.0f} s)')
        t0 = time.perf_counter()
        off = offline.result()
        wait_s = time.perf_counter() - t0
        paths, fig_s = off['paths'], off['seconds'].get('figures', 0.0)
        if not paths:  # a bag is the graph's: the figures now
            paths, fig_s, _cpu = pool.submit(
                _figures_work, [b for _u, _h, b in cases], str(out / 'figures')).result()
        for use, bag in graphs:
            dq, n = _check(Path(bag), checks[use])
            eprint(f'demo: graph vs offline simulator ({rows[use]["label"]}): max |dq| = '
                   f'{dq:.1e} rad on both arms over the first {n:,} samples')
            if dq != 0.0:
                eprint('demo: the graph and the offline simulator differ')
                return 1
        for use, how, bag in cases:
            if how == 'offline':
                rows[use].update(off['metrics'][bag])
                did.append(f'{rows[use]["label"]}: the offline simulator, {off["steps"]} '
                           f'steps ({off["seconds"][bag]:.0f} s in the worker)')
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    table = [rows[True], rows[False]]
    print(format_metrics_table(table))
    ratio = [y / x for x, y in zip(table[0]['tracking_rms_rad'], table[1]['tracking_rms_rad'])]
    print('the observer cuts RMS tracking error by ' + ', '.join(f'{r:.0f}x' for r in ratio)
          + ' (joint 1, joint 2)')
    if not whole:
        which = 'both cases' if len(graphs) > 1 else 'the case with the NDOB'
        print(f'the graph ran the first {window:g} s of {which} '
              f'({", ".join(b for _u, b in graphs)}) and equals the offline run there '
              f'sample for sample; --graph-seconds {duration:g} runs all of it')
    print(f'bags: {", ".join(b for _u, _h, b in cases)}')
    print(f'figures: {", ".join(paths)} ({fig_s:.1f} s in the worker)')
    total = time.perf_counter() - t_start
    print(f'demo: {"; ".join(did)}; the graph waited {wait_s:.1f} s for the worker; '
          f'{total:.0f} s in all')
    _print_projection(total, t_graph, graph_rates, loop_before, loop_seconds(),
                      offline_steps_per_s())
    return 0


def _verdict(projected: float) -> str:
    return f'{"within" if projected < GOAL_S else "over"} the {GOAL_S:.0f} s goal'


def _print_projection(total: float, t_graph: float, rates: list[float],
                      loop_before: tuple[float, float], loop_after: tuple[float, float],
                      offline_rate: float) -> None:
    """The demo's time scaled to the reference machine two ways: by the paper rig's offline
    loop (the demo's own workload; its steps/s here against the reference machine's bench
    figure), which gives the verdict, and by a bare ``for`` loop (an upper estimate: the
    reference loop's 1.7-1.9 s does not say how it was written, and a loop in a function,
    timed here, runs 1.5-2x faster than one at module level). The loop's CPU time says how
    busy the machine is (the share of a core this process got); a busy machine makes both
    rough."""
    wall = (loop_before[0] + loop_after[0]) / 2
    cpu = (loop_before[1] + loop_after[1]) / 2
    loop_scale = REFERENCE_LOOP_S / wall
    scale = offline_rate / REFERENCE_OFFLINE_STEPS_PER_S
    share = cpu / wall
    print(f"demo: the paper rig's offline loop runs {offline_rate:,.0f} steps/s here now, the "
          f"slow reference machine's bench {REFERENCE_OFFLINE_STEPS_PER_S:,.0f} (issue 12): "
          f'{scale:.1f}x its speed here; a 10 M-iteration loop in a function takes {wall:.2f} s '
          f'here ({loop_before[0]:.2f} s at the start, {loop_after[0]:.2f} s at the end), '
          f'{REFERENCE_LOOP_RANGE} there: {loop_scale:.1f}x at {REFERENCE_LOOP_S} s')
    graph = ', '.join(f'{r:,.0f} steps/s here, about {r / scale:,.0f} there' for r in rates)
    projected = total * scale
    print(f'demo: graph {graph}; the demo {total:.0f} s here ({t_graph:.0f} s of it the '
          f'graph) -> about {projected:.0f} s there ({total * loop_scale:.0f} s by the bare '
          f'loop), {_verdict(projected)}')
    if share < BUSY_SHARE:
        print(f'demo: this machine is busy (the loop got {share:.0%} of a core): the '
              'projection is rough; run the demo on a quiet machine for the figure')


if __name__ == '__main__':
    sys.exit(main())
