#!/usr/bin/env python3
"""``record_result`` CPU seconds: the per-message path (A) and the bulk path (B), alternated.

One offline run of the scenario, then ``A B A B ...`` in the same process (after one
untimed call of each, which imports rosbags' typestore), each writing the same bag; prints
the CPU seconds (``time.process_time()``) of each call and the ratio of each pair. The
machine is shared, so compare the ratios. Not a test: it prints figures.

    python scripts/bench_record.py [--scenario paper] [--duration 60] [--pairs 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    from teleop_ndob_ros.analysis.record import record_result
    from teleop_ndob_ros.bench.harness import machine_info
    from teleop_ndob_ros.config import load_rig
    from teleop_ndob_ros.core.simulation import simulate_discrete
    from teleop_ndob_ros.scenario import loop_setup

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='paper')
    parser.add_argument('--duration', type=float, default=None,
                        help="run length, s (default: the scenario's)")
    parser.add_argument('--pairs', type=int, default=3, help='A B pairs')
    args = parser.parse_args()
    common = {} if args.duration is None else {'duration_s': args.duration,
                                               't_from_s': args.duration / 2}
    rig = load_rig(None, args.scenario, {'common': common})
    c0 = time.process_time()
    res = simulate_discrete(loop_setup(rig))
    print(f'{args.scenario}, {rig.common.duration_s:g} s: simulation '
          f'{time.process_time() - c0:.2f} s CPU')
    with tempfile.TemporaryDirectory() as tmp:
        def run(name: str, bulk: bool) -> float:
            c = time.process_time()
            record_result(res, rig, Path(tmp) / name, scenario=args.scenario, bulk=bulk,
                          overwrite=True)
            return time.process_time() - c

        run('warm_a', False)
        run('warm_b', True)
        for i in range(args.pairs):
            a, b = run(f'a{i}', False), run(f'b{i}', True)
            print(f'pair {i + 1}: per-message {a:.3f} s  bulk {b:.3f} s  ratio {a / b:.1f}x')
    m = machine_info()
    print(f"machine: {m['cores']} cores, {m['cpu_model']}, load {m['load_avg']}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
