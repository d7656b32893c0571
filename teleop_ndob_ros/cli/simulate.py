"""``teleop-ndob simulate``: the offline simulation of the whole loop."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from .. import argtypes as at
from .errors import CliError
from .link import add_link_options
from .options import add_feedback_options, add_run_options, rig_from_args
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
    b.add_argument('--observer', choices=('ndob', 'momentum', 'both'), default='ndob',
                   help='which observers run on the slave')
    b.add_argument('--estimate-used', choices=('ndob', 'momentum'), default=None,
                   help='the estimate the TTC cancels and the master feels (default: the '
                   'NDOB when it runs)')
    b.add_argument('--momentum-gain', type=at.finite_float(0.0, 1e4, lo_open=True), default=10.0,
                   metavar='K_O', help='momentum observer gain, 1/s (default 10: the '
                   "paper L's natural frequency)")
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
    setup = bilateral_setup(loop_setup(rig, delay_steps=args.delay_steps), args)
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


def bilateral_setup(setup: Any, args: argparse.Namespace) -> Any:
    """``setup`` with the ``--observer`` flags applied (the ``--feedback-*`` and ``--tdpa``
    flags are in the rig already, :func:`~.options.feedback_overrides`, and so is their
    slave→master path: the link when the run has one)."""
    import dataclasses

    used = args.estimate_used or ('momentum' if args.observer == 'momentum' else 'ndob')
    return dataclasses.replace(setup, observer=args.observer, estimate_used=used,
                               momentum_gain=args.momentum_gain)
