"""The run flags shared by ``simulate``, ``run`` and ``sweep``, and the parameter set they
resolve to."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from .. import argtypes as at
from ..config import load_config, resolve, sample_grid
from ..core.errors import OutOfRangeError
from ..core.human import INTENDED_PATHS
from ..core.momentum import OBSERVERS, resolve_estimates
from ..core.tdpa import TDPA_MODES
from ..params import (
    ESTIMATES,
    CommonParams,
    FeedbackParams,
    HumanForceParams,
    RigParams,
    flat_fields,
)
from .errors import CliError
from .output import eprint


def _common_param_type(name: str, unit: str) -> Callable[[str], float]:
    # A flag that sets a /** parameter accepts exactly that parameter's range.
    spec = {s.name: s for s in flat_fields(CommonParams)}[name]
    lo, hi = spec.range if spec.range is not None else (None, None)
    return at.finite_float(lo, hi, unit=unit)


def add_run_options(p: argparse.ArgumentParser, *, rate: bool = True) -> None:
    """``--config --scenario --no-ndob --duration --rate --t-from --json``."""
    p.add_argument('--config', metavar='FILE', help='ROS 2 params YAML (default: the '
                   "package's config/teleop.yaml)")
    p.add_argument('--scenario', default='paper', metavar='NAME',
                   help='named scenario of the config file (default: paper)')
    p.add_argument('--no-ndob', action='store_true',
                   help='the TTC does not cancel the estimate (the paper "without observer")')
    p.add_argument('--duration', type=_common_param_type('duration_s', 's'), metavar='S',
                   help='run length (s)')
    if rate:
        p.add_argument('--rate', type=_common_param_type('rate_hz', 'Hz'), metavar='HZ',
                       help='control rate (Hz)')
    p.add_argument('--t-from', type=_common_param_type('t_from_s', 's'), metavar='S',
                   help='metrics skip the transient before this time (s)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')


def _feedback_range(name: str) -> tuple[float, float]:
    spec = {s.name: s for s in flat_fields(FeedbackParams)}[name]
    assert spec.range is not None
    return spec.range


def add_feedback_options(g: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """``--feedback-gain --feedback-delay-steps --feedback-space --feedback-loopback
    --tdpa`` (``simulate`` and ``run``): ``master_sim.feedback.*`` (docs/bilateral.md). The
    slave→master path is the rig's link when it has one (the YAML ``link`` section,
    ``simulate --master-*``), the same settings both ways."""
    lo, hi = _feedback_range('gain')
    g.add_argument('--feedback-gain', type=at.finite_float(lo, hi), default=None,
                   metavar='K_F', help='reflect K_f d̂ to the master, with the operator '
                   "modelled as an impedance (0: the model alone, bit for bit today's loop)")
    g.add_argument('--feedback-delay-steps', type=at.bounded_int(0, at.MAX_STEPS), default=0,
                   metavar='N', help='slave→master delay of d̂ on the loopback, whole samples '
                   '(over a link, the link sets it)')
    g.add_argument('--feedback-space', choices=('joint', 'task'), default='joint',
                   help='reflect d̂ per joint, or as the tip force through the Jacobians')
    g.add_argument('--feedback-loopback', action='store_true',
                   help='d̂ returns directly even when the master crosses a link (default: '
                   'over the same link, back: its delay, jitter and loss, its own draws)')
    g.add_argument('--tdpa', choices=TDPA_MODES, default='off',
                   help='time-domain passivity control on the feedback channel')
    add_intended_path_options(g)


def add_intended_path_options(g: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """``--intended-path --circle-radius --circle-period``: ``human_force.intended_path``
    and ``human_force.circle.*``, the operator's intended motion (docs/bilateral.md)."""
    spec = {s.name: s for s in flat_fields(HumanForceParams)}
    radius, period = spec['circle.radius_m'], spec['circle.period_s']
    assert radius.range is not None and period.range is not None
    g.add_argument('--intended-path', choices=INTENDED_PATHS, default=None,
                   help="the operator's intended motion: the master's own (45) path (model), "
                   'or a circle of the hand in task space from its start (URDF arms); '
                   'default: human_force.intended_path')
    g.add_argument('--circle-radius', type=at.finite_float(*radius.range), default=None,
                   metavar='M', help=f'--intended-path circle: radius, m (default '
                   f'{radius.default:g})')
    g.add_argument('--circle-period', type=at.finite_float(*period.range), default=None,
                   metavar='S', help=f'--intended-path circle: one turn, s (default '
                   f'{period.default:g})')


def intended_path_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``human_force`` overrides of :func:`add_intended_path_options`' flags.

    :raises CliError: ``--intended-path circle`` without ``--feedback-gain`` (the operator
        model runs only in the bilateral loop).
    """
    out: dict[str, Any] = {}
    path = getattr(args, 'intended_path', None)
    if path is not None:
        if path != 'model' and getattr(args, 'feedback_gain', None) is None:
            raise CliError('--intended-path acts on the bilateral loop: expected '
                           '--feedback-gain too (0: the operator model without feedback)')
        out['intended_path'] = path
    for flag, key in (('circle_radius', 'circle.radius_m'), ('circle_period', 'circle.period_s')):
        if getattr(args, flag, None) is not None:
            out[key] = getattr(args, flag)
    return out


def feedback_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``master_sim`` overrides of :func:`add_feedback_options`' flags ({} without
    ``--feedback-gain``)."""
    gain = getattr(args, 'feedback_gain', None)
    if gain is None:
        if getattr(args, 'tdpa', 'off') != 'off' or getattr(args, 'feedback_delay_steps', 0):
            raise CliError('--tdpa and --feedback-delay-steps act on the feedback channel: '
                           'expected --feedback-gain too')
        return {}
    return {'feedback.enabled': True, 'feedback.gain': gain,
            'feedback.delay_steps': args.feedback_delay_steps, 'feedback.tdpa': args.tdpa,
            'feedback.space': args.feedback_space,
            'feedback.over_link': not getattr(args, 'feedback_loopback', False)}


def add_observer_options(g: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """``--observer --estimate-used --feedback-estimate --momentum-gain`` (``simulate`` and
    ``run``): ``ndob.*`` (docs/bilateral.md)."""
    g.add_argument('--observer', choices=OBSERVERS, default=None,
                   help='which observers run on the slave (default: ndob.observer)')
    g.add_argument('--estimate-used', choices=ESTIMATES, default=None,
                   help='the estimate the TTC cancels (default: ndob.estimate_used, the '
                   'NDOB when it runs)')
    g.add_argument('--feedback-estimate', choices=ESTIMATES, default=None,
                   help='the estimate the master feels (default: ndob.feedback_estimate, '
                   'the one the TTC cancels)')
    g.add_argument('--momentum-gain', type=at.finite_float(0.0, 1e4, lo_open=True),
                   default=None, metavar='K_O', help='momentum observer gain, 1/s (default: '
                   "ndob.momentum_gain, 10: the paper L's natural frequency)")


def observer_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``ndob`` overrides of :func:`add_observer_options`' flags; a new ``--observer``
    resets the two selections to their defaults (which follow it)."""
    out: dict[str, Any] = {}
    if getattr(args, 'observer', None) is not None:
        out = {'observer': args.observer, 'estimate_used': '', 'feedback_estimate': ''}
    for name in ('estimate_used', 'feedback_estimate', 'momentum_gain'):
        if getattr(args, name, None) is not None:
            out[name] = getattr(args, name)
    return out


def rig_from_args(args: argparse.Namespace) -> RigParams:
    """Resolve config + scenario + flags into the run's complete parameter set."""
    common: dict[str, Any] = {}
    if getattr(args, 'duration', None) is not None:
        common['duration_s'] = args.duration
    if getattr(args, 'rate', None) is not None:
        common['rate_hz'] = args.rate
    if getattr(args, 't_from', None) is not None:
        common['t_from_s'] = args.t_from
    if getattr(args, 'timing', None) is not None:
        common['timing'] = args.timing
    if getattr(args, 'rt_priority', None) is not None:
        common['rt_priority'] = args.rt_priority
    if getattr(args, 'lockstep_sched', None) is not None:
        common['lockstep_sched'] = args.lockstep_sched
    if getattr(args, 'cpu_affinity', None) is not None:
        common['cpu_affinity'] = '' if args.cpu_affinity == 'none' else args.cpu_affinity
    overrides: dict[str, dict[str, Any]] = {'common': common}
    if getattr(args, 'no_ndob', False):
        overrides['ttc'] = {'use_observer': False}
    if feedback := feedback_overrides(args):
        overrides['master_sim'] = feedback
    if observers := observer_overrides(args):
        overrides['ndob'] = observers
    if intended := intended_path_overrides(args):
        overrides['human_force'] = intended
    cfg = load_config(args.config)
    if 'duration_s' in common and 't_from_s' not in common:
        # The file's t_from_s is for its own duration: a shorter run keeps its second half.
        base = resolve(cfg, args.scenario, {k: v for k, v in overrides.items() if k != 'common'}
                       | {'common': {k: v for k, v in common.items() if k != 'duration_s'}})
        if base.common.t_from_s >= common['duration_s']:
            common['t_from_s'] = common['duration_s'] / 2
            eprint(f'note: --duration {common["duration_s"]:g} is not longer than the '
                   f'scenario t_from_s = {base.common.t_from_s:g}; metrics from '
                   f't = {common["t_from_s"]:g} s (set --t-from to choose)')
    rig = resolve(cfg, args.scenario, overrides)
    if (getattr(args, 'circle_radius', None) is not None
            or getattr(args, 'circle_period', None) is not None) \
            and rig.human_force.intended_path != 'circle':
        raise CliError('--circle-radius and --circle-period shape the intended circle: '
                       f'expected --intended-path circle, got human_force.intended_path = '
                       f'{rig.human_force.intended_path!r}')
    try:
        resolve_estimates(rig.ndob.observer, rig.ndob.estimate_used, rig.ndob.feedback_estimate)
    except OutOfRangeError as exc:
        raise CliError(f'--observer/--estimate-used/--feedback-estimate: {exc}') from None
    c = rig.common
    steps = sample_grid(rig).steps
    if steps < 1:
        raise CliError(f'duration {c.duration_s:g} s at {c.rate_hz:g} Hz: shorter than one '
                       f'period ({1 / c.rate_hz:g} s); expected at least one step')
    if steps > at.MAX_STEPS:
        raise CliError(f'duration {c.duration_s:g} s at {c.rate_hz:g} Hz = {steps:,} steps: '
                       f'expected at most {at.MAX_STEPS:,} (shorten --duration or lower --rate)')
    return rig
