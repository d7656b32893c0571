"""``teleop-ndob run``: the whole graph, as processes (default) or in one process.

``scripts/run_rig.py`` is the same command as a plain script: it uses :func:`add_arguments`
and :func:`cmd_run`.
"""

from __future__ import annotations

import argparse
import signal
import sys

from .. import argtypes as at
from ..graph.layout import LAYOUTS, LOCKSTEP_DEFAULT, REALTIME_DEFAULT
from ..graph.options import EXECUTORS, GRAPH_TIMEOUT_S, SLAVES, STEP_TIMEOUT_S
from ..graph.verdict import Thresholds
from ..params import TIMING_MODES
from .errors import CliError
from .options import add_feedback_options, add_observer_options, add_run_options, rig_from_args
from .output import eprint, format_metrics_table

_TH = Thresholds()
_SHARE = at.finite_float(0.0, 1.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Every ``run`` flag (the shared run options plus the graph's own)."""
    add_run_options(p)
    p.add_argument('--timing', choices=TIMING_MODES,
                   help='lockstep: deterministic, /clock advances when the step command '
                   'arrived (default from the config); realtime: every node on its own timer')
    bil = p.add_argument_group('bilateral (docs/bilateral.md)')
    add_feedback_options(bil)
    add_observer_options(bil)
    p.add_argument('--slave', choices=SLAVES, default='sim',
                   help='sim: slave_sim; external: a ros2_control driver on the same domain '
                   'publishing slave/joint_states and taking slave/effort_controller/commands')
    p.add_argument('--home', action='store_true',
                   help='before tele-operation, lead the slave from where it is to '
                   'master_sim.home_q_rad at master_sim.home_speed_rad_s (peak), then start '
                   'there at rest')
    p.add_argument('--master', default='sim', metavar='sim|replay:BAG',
                   help='sim: human_force + master_sim; replay:BAG: the master topics of a bag')
    p.add_argument('--layout', choices=LAYOUTS, default=None,
                   help='which process hosts which node: per-node (one each), sides (robot '
                   'side and controller side), single (all in this process); default: '
                   f'{REALTIME_DEFAULT} in realtime, {LOCKSTEP_DEFAULT} in lockstep '
                   '(docs/performance.md)')
    p.add_argument('--single-process', action='store_true',
                   help='the same as --layout single')
    p.add_argument('--rt-priority', type=at.bounded_int(0, 99), default=None, metavar='N',
                   help='realtime: SCHED_FIFO priority of the rig processes, as '
                   "ros2_control's thread_priority, e.g. 50 (default: common.rt_priority, 0: "
                   'the normal scheduler; docs/performance.md, "Realtime priority")')
    p.add_argument('--cpu-affinity', choices=('auto', 'none'), default=None,
                   help='realtime: auto puts the robot side and the controller side on CPUs '
                   'of their own, the runner on the rest, within the CPUs the run may use; '
                   'none leaves it to the system (default: common.cpu_affinity, auto; '
                   'docs/performance.md, "CPU affinity")')
    p.add_argument('--lockstep-sched', choices=('batch', 'normal'), default=None,
                   help='lockstep: batch runs every rig process on SCHED_BATCH, 1.1-1.5x '
                   'faster on an otherwise idle machine, 2.6-3.3x slower beside CPU-bound '
                   'work; normal: the normal scheduler (default: common.lockstep_sched, '
                   'normal; docs/performance.md, "Lockstep scheduling")')
    p.add_argument('--hosts', choices=('one', 'netns'), default='one',
                   help='netns: the master side and the slave side in two network '
                   'namespaces joined by a veth (root; default layout sides: '
                   'docs/network.md)')
    p.add_argument('--strict-rate', type=_SHARE, default=None, metavar='SHARE',
                   help='realtime: exit 1 when more than this share of sample periods '
                   'was missed (0.001 = 0.1 %%)')
    p.add_argument('--executor', choices=EXECUTORS, default='events',
                   help="the runner's executor (EventsExecutor or SingleThreadedExecutor)")
    p.add_argument('--domain-id', type=at.domain_id, metavar='N',
                   help='ROS domain id (default: lease a free private one)')
    p.add_argument('--record', metavar='DIR', help='keep the rosbag2 MCAP bag of the run')
    p.add_argument('--view', type=at.bounded_int(0, 65535), nargs='?', const=8765, default=None,
                   metavar='PORT',
                   help='serve the run live to Foxglove on ws://127.0.0.1:PORT (default '
                   'PORT 8765; docs/foxglove.md)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --record DIR')
    p.add_argument('--step-timeout', type=at.timeout_s, default=STEP_TIMEOUT_S, metavar='S',
                   help=f'lockstep: a step waiting longer is reported as slow; the run fails '
                   f'only if a node is dead or stopped (default {STEP_TIMEOUT_S:g} s)')
    p.add_argument('--graph-timeout', type=at.timeout_s, default=GRAPH_TIMEOUT_S, metavar='S',
                   help=f'fail start-up when no more endpoint of the graph matched for this '
                   f'long (default {GRAPH_TIMEOUT_S:g} s)')
    p.add_argument('--allow-restart', action='store_true',
                   help='a node process that exits is reported, not fatal: restart it by hand')
    p.add_argument('--allow-external-commanders', action='store_true',
                   help='accept commands, master states and estimates from publishers '
                   'outside the rig (untagged; see docs/security.md)')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    p.add_argument('--strict', action='store_true',
                   help='a degraded verdict (rejections, watchdog trips) exits 3')
    p.add_argument('--max-reject-share', type=_SHARE, default=_TH.max_reject_share,
                   metavar='F', help='failed when a node rejects more than this share of '
                   f'one input (default {_TH.max_reject_share:g})')
    p.add_argument('--degraded-reject-share', type=_SHARE,
                   default=_TH.degraded_reject_share, metavar='F',
                   help='degraded when a node rejects more than this share of one input '
                   f'(default {_TH.degraded_reject_share:g}: any rejection)')
    p.add_argument('--min-samples-share', type=_SHARE, default=_TH.min_samples_share,
                   metavar='F', help='failed when fewer than this share of the planned '
                   f'commands were published (default {_TH.min_samples_share:g})')
    p.add_argument('--max-stream-gap', type=at.timeout_s, default=_TH.max_stream_gap_s,
                   metavar='S',
                   help='realtime: failed when the slave stream pauses longer than this; '
                   f"shorter pauses beyond the TTC's state_timeout_s are degraded "
                   f'(default {_TH.max_stream_gap_s:g} s)')


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``run``."""
    p = sub.add_parser('run', help='run the ROS graph (lockstep or realtime)',
                       description=(__doc__ or '').split('\n\n')[0])
    add_arguments(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    """Run the graph; a bad flag, threshold or security request is refused before any node
    starts (:class:`~.errors.CliError` and the package's errors, through the funnel)."""
    from ..analysis.run_metrics import analyse_run
    from ..graph.result import print_result
    from ..graph.runner import run_graph
    from ..nodes.security import security_refusal

    refusal = security_refusal()
    if refusal is not None:
        raise CliError(refusal)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise CliError(f'--domain-id {args.domain_id}: expected 0 to 232')
    rig = rig_from_args(args)  # every config error before any node starts
    thresholds = Thresholds(max_reject_share=args.max_reject_share,
                            degraded_reject_share=args.degraded_reject_share,
                            min_samples_share=args.min_samples_share,
                            max_stream_gap_s=args.max_stream_gap)
    try:
        result = run_graph(
            rig, scenario=args.scenario, timing=args.timing,
            single_process=args.single_process, layout=args.layout,
            strict_rate=args.strict_rate, slave=args.slave, master=args.master,
            domain_id=args.domain_id, record_dir=args.record, overwrite=args.overwrite,
            executor=args.executor, step_timeout_s=args.step_timeout,
            graph_timeout_s=args.graph_timeout, allow_restart=args.allow_restart,
            t_from_s=args.t_from, quiet=args.quiet, home=args.home,
            allow_external_commanders=args.allow_external_commanders,
            thresholds=thresholds, strict=args.strict, analyse=analyse_run, view=args.view,
            hosts=args.hosts,
            argv=argv if argv is not None else ['teleop-ndob', *sys.argv[1:]])
    except KeyboardInterrupt:  # a second Ctrl-C while stopping: still one answer
        eprint('teleop-ndob run: error: interrupted by SIGINT while stopping')
        if args.json:
            import json

            print(json.dumps({'ok': False, 'interrupted': 'SIGINT',
                              'error': 'interrupted by SIGINT while stopping'}))
        return 130
    # The run is over: a Ctrl-C now would leave a JSON that disagrees with the exit status.
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        old = None
    try:
        return print_result(result, json_out=args.json, table=format_metrics_table,
                            eprint=eprint)
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
