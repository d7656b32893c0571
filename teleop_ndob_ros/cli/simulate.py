"""``teleop-ndob simulate``: the offline simulation of the whole loop."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from .. import argtypes as at
from .errors import CliError
from .link import add_link_options
from .options import add_feedback_options, add_observer_options, add_run_options, rig_from_args
from .output import emit, eprint


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``simulate``."""
    p = sub.add_parser('simulate', help='offline simulation of the whole loop')
    add_run_options(p)
    p.add_argument('--delay-steps', type=at.bounded_int(0, at.MAX_STEPS), default=0,
                   metavar='N',
                   help='hold each command back N samples (models graph latency)')
    add_link_options(p)  # the master across a link (docs/network.md)
    b = p.add_argument_group('bilateral (docs/bilateral.md)')
    add_feedback_options(b)
    add_observer_options(b)
    p.add_argument('--continuous', action='store_true',
                   help='continuous-time reference (solve_ivp) instead of the sampled loop')
    p.add_argument('--record', metavar='DIR', help='write the run as a rosbag2 MCAP bag')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --record DIR')
    p.set_defaults(func=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    from ..analysis.bilateral import bilateral_metrics
    from ..analysis.link import offline_link_metrics, with_link_flags
    from ..core.simulation import simulate_continuous, simulate_discrete
    from ..scenario import loop_setup, result_metrics

    rig = with_link_flags(rig_from_args(args), args)  # --master-* (docs/network.md)
    setup = loop_setup(rig, delay_steps=0)
    if args.delay_steps > setup.steps:
        raise CliError(f"--delay-steps {args.delay_steps}: expected at most the run's "
                       f'{setup.steps} steps ({rig.common.duration_s:g} s at '
                       f'{rig.common.rate_hz:g} Hz); a longer delay never delivers a command')
    setup = loop_setup(rig, delay_steps=args.delay_steps)
    mode = 'continuous' if args.continuous else 'discrete'
    eprint(f'simulate: {args.scenario}, {mode}, {rig.common.duration_s} s at '
           f'{rig.common.rate_hz} Hz, NDOB {"on" if rig.ttc.use_observer else "off"}')
    t0 = time.perf_counter()
    res = simulate_continuous(setup) if args.continuous else simulate_discrete(setup)
    elapsed = time.perf_counter() - t0
    eprint(f'simulate: {setup.steps} steps in {elapsed:.2f} s '
           f'({setup.steps / elapsed:,.0f} steps/s)')
    m: dict[str, Any] = result_metrics(rig, res, scenario=args.scenario)
    m['mode'] = mode
    m['delay_steps'] = args.delay_steps
    m.update(bilateral_metrics(res, feedback_gain=args.feedback_gain,
                               t_from_s=float(m.get('t_from_s', 0.0))))
    link = offline_link_metrics(res, rig)
    if link is not None:
        m['link'] = link
    if getattr(args, 'record', None):
        from ..analysis.record import record_result

        path = record_result(res, rig, args.record, scenario=args.scenario,
                             overwrite=args.overwrite, argv=sys.argv)
        eprint(f'simulate: recorded {path}')
    emit(m, args, [m])
    return 0

