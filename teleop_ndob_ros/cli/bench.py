"""``teleop-ndob bench``: measure the offline loop, sweeps, graph, recorder and bag
analysis (:func:`~teleop_ndob_ros.bench.harness.run_bench`); JSON + Markdown."""

from __future__ import annotations

import argparse
import json

from .output import eprint


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``bench``."""
    p = sub.add_parser('bench', help='measure the offline loop, sweeps, graph, '
                       'recorder and bag analysis; JSON + Markdown')
    p.add_argument('--quick', action='store_true',
                   help='shorter measurements (< 60 s in all), same keys')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--out', default='bench-results', metavar='DIR',
                   help='directory for bench.json and bench.md (default ./bench-results)')
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    from ..bench.harness import run_bench
    from ..bench.report import markdown, write_outputs

    result = run_bench(quick=args.quick, progress=lambda m: eprint(f'bench: {m}'))
    js, md = write_outputs(result, args.out)
    for e in result['errors']:
        eprint(f'bench: not measured: {e}')
    eprint(f'bench: wrote {js} and {md} in {result["bench_elapsed_s"]:.1f} s')
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(markdown(result), end='')
    return 0
