"""``teleop-ndob simulate``: the offline simulation of the whole loop."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from .. import argtypes as at
from .errors import CliError
from .link import add_link_options
from .options import add_run_options, rig_from_args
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
    b.add_argument('--feedback-gain', type=at.finite_float(0.0, 10.0), default=None,
                   metavar='K_F', help='reflect K_f d̂ to the master, with the operator '
                   "modelled as an impedance (0: the model alone, bit for bit today's loop)")
    b.add_argument('--feedback-delay-steps', type=at.bounded_int(0, at.MAX_STEPS), default=0,
                   metavar='N', help='slave→master delay of d̂, whole samples')
    b.add_argument('--feedback-space', choices=('joint', 'task'), default='joint',
                   help='reflect d̂ per joint, or as the tip force through the Jacobians')
    b.add_argument('--tdpa', choices=('off', 'one_port', 'two_port'), default='off',
                   help='time-domain passivity control on the feedback channel')
    b.add_argument('--intended-path', choices=('model', 'circle'), default='model',
                   help="the operator's intended motion: the master's own (45) path, or a "
                   'circle of the hand in task space from its start (URDF arms)')
    b.add_argument('--circle-radius', type=at.finite_float(0.0, 2.0), default=0.09,
                   metavar='M', help='--intended-path circle: radius, m (default 0.09)')
    b.add_argument('--circle-period', type=at.finite_float(0.0, 1e6, lo_open=True),
                   default=10.0, metavar='S', help='--intended-path circle: one turn, s')
    b.add_argument('--observer', choices=('ndob', 'momentum', 'both'), default=None,
                   help='which observers run on the slave (default: ndob.observer)')
    b.add_argument('--estimate-used', choices=('ndob', 'momentum'), default=None,
                   help='the estimate the TTC cancels (default: ndob.estimate_used, the '
                   'NDOB when it runs)')
    b.add_argument('--feedback-estimate', choices=('ndob', 'momentum'), default=None,
                   help='the estimate the master feels (default: ndob.feedback_estimate, '
                   'the one the TTC cancels)')
    b.add_argument('--momentum-gain', type=at.finite_float(0.0, 1e4, lo_open=True),
                   default=None, metavar='K_O', help='momentum observer gain, 1/s (default: '
                   "ndob.momentum_gain, 10: the paper L's natural frequency)")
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
    rig = with_observer_flags(rig, args)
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
    """``setup`` with the ``--feedback-*`` and ``--tdpa`` flags applied."""
    import dataclasses

    from ..core.bilateral import FeedbackSetup
    from ..core.human import CirclePath

    fb = None
    circle = (None if args.intended_path == 'model'
              else CirclePath(radius_m=args.circle_radius, period_s=args.circle_period))
    if args.feedback_gain is not None:
        fb = FeedbackSetup(gain=args.feedback_gain, delay_steps=args.feedback_delay_steps,
                           tdpa=args.tdpa, space=args.feedback_space, intended=circle)
    elif args.tdpa != 'off' or args.feedback_delay_steps or circle is not None:
        raise CliError('--tdpa, --feedback-delay-steps and --intended-path act on the '
                       'bilateral loop: expected --feedback-gain too (0: the operator model '
                       'without feedback)')
    return dataclasses.replace(setup, feedback=fb)


def with_observer_flags(rig: Any, args: argparse.Namespace) -> Any:
    """``rig`` with ``--observer``, ``--estimate-used``, ``--feedback-estimate`` and
    ``--momentum-gain`` set on its ``ndob`` parameters (so the run record holds them and
    :func:`~teleop_ndob_ros.scenario.loop_setup` resolves them as the node does)."""
    import dataclasses

    from ..core.errors import OutOfRangeError
    from ..core.momentum import resolve_estimates

    p = rig.ndob
    if args.observer is not None:  # a new observer: the defaults follow it
        p = dataclasses.replace(p, observer=args.observer, estimate_used='',
                                feedback_estimate='')
    for name in ('estimate_used', 'feedback_estimate', 'momentum_gain'):
        if getattr(args, name) is not None:
            p = dataclasses.replace(p, **{name: getattr(args, name)})
    try:
        resolve_estimates(p.observer, p.estimate_used, p.feedback_estimate)
    except OutOfRangeError as exc:
        raise CliError(f'--observer/--estimate-used/--feedback-estimate: {exc}') from None
    return dataclasses.replace(rig, ndob=p)
