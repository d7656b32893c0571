"""Start the graph, run it, stop it: the engine of ``teleop-ndob run``.

:func:`run_graph` is the Python API (tests, benchmarks); ``teleop-ndob run`` and
``scripts/run_rig.py`` call it. One run:

1. the resolved parameters go to a params file in a temporary directory;
2. isolation: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` for the runner and every child,
   and a private domain id leased from :mod:`teleop_ndob_ros.domains` (an explicit one is
   leased too, refused while another run holds it, and the domain probed for another rig);
3. the nodes start, each in its own process (``python -m teleop_ndob_ros.nodes.<name>
   --ros-args --params-file F``, its own session so a terminal's Ctrl-C reaches only the
   runner, and ``PR_SET_PDEATHSIG`` so even a killed runner leaves no orphan), or all as
   objects in the runner's executor with ``single_process``; the coordinator
   (:mod:`teleop_ndob_ros.nodes.coordinator`) and the recorder
   (:class:`~teleop_ndob_ros.nodes.recorder.RecorderNode`) always live in the runner;
4. the runner waits until the graph is complete: every node's publishers and subscriptions
   are on the graph, and its own endpoints (``/clock`` publisher, command subscription,
   recorder subscriptions) are matched with all of them, with a timeout whose message
   names what is missing;
5. it steps (lockstep) or lets the nodes run on their own timers (realtime), printing
   progress on stderr about once a second, polling the children every
   :data:`POLL_S`; a dead child, a lockstep step that times out, Ctrl-C or SIGTERM ends the
   run at once;
6. it stops the children (SIGINT, then SIGTERM, then SIGKILL, each after a timeout), closes
   the bag (always complete and valid) and hands it to the ``analyse`` callback of the
   options (the CLI passes :func:`teleop_ndob_ros.analysis.run_metrics.analyse_run`: graph/
   does not import the analysis), plus in realtime the timing figures
   (:func:`~.figures.realtime_figures`).

Without ``record_dir`` the bag goes to the temporary directory and is deleted at the end:
the metrics always come from recorded data.

The parts, one concern each: :mod:`.options` (what is asked, checked), :mod:`.processes`
(child processes), :mod:`.readiness` (is the graph up), :mod:`.run` (the run itself),
:mod:`.result` (the outcome and its printing), :mod:`.console` (progress on stderr),
:mod:`.signals` (signals, executor), :mod:`.figures` (realtime timing figures).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

from .. import __version__, topics
from ..config import write_params_file
from ..nodes.security import security_requested
from ..params import NODE_NAMES, RigParams
from .calibrate import strict_rate_error
from .console import Progress
from .figures import add_realtime_figures
from .layout import resolve_layout
from .netns import NetnsError, two_hosts
from .options import RunError, RunOptions, parse_master, resolve_run
from .result import RunResult
from .run import GraphRun, RunPlan
from .signals import Signals


def run_graph(rig: RigParams | None = None, options: RunOptions | None = None,
              **overrides: Any) -> RunResult:
    """Run the graph once; see the module docstring.

    :param rig: the resolved parameters; default: ``options.config`` + ``scenario`` with
        ``duration_s``, ``rate_hz``, ``timing`` and ``t_from_s`` applied. When ``rig`` is
        given, ``timing`` (if not None) overrides its ``common.timing``.
    :param options: how to run (:class:`~.options.RunOptions`); default: the defaults.
    :param overrides: :class:`~.options.RunOptions` fields by keyword, applied on
        ``options`` (``run_graph(rig, single_process=True, quiet=True)``).
    :raises RunError: for a bad option (before anything starts).
    :raises ConfigError: for bad parameters (before anything starts).
    """
    o = dataclasses.replace(options, **overrides) if options is not None else RunOptions(
        **overrides)
    from ..config import with_link

    rig = with_link(resolve_run(rig, o))
    timing = rig.common.timing
    if o.hosts == 'netns' and o.layout is None and not o.single_process:
        o = dataclasses.replace(o, layout='sides')  # a process per network side
    layout = resolve_layout(o.layout, single_process=o.single_process, timing=timing,
                            security=security_requested())
    if o.hosts == 'netns' and layout == 'single':
        raise RunError('--hosts netns: the nodes must run in child processes on their side; '
                       'expected --layout sides or per-node, not single')
    if security_requested() and layout == 'sides':
        raise RunError('--layout sides: with ROS_SECURITY_ENABLE=true every node needs its '
                       'own SROS2 enclave, so its own process: use --layout per-node')
    o = dataclasses.replace(o, layout=layout, single_process=layout == 'single')
    master_bag = parse_master(o.master)[1]
    nodes = tuple(n for n in NODE_NAMES
                  if not (n == 'link' and not rig.link.enabled)
                  and not (n == 'slave_sim' and o.slave == 'external')
                  and not (n in ('human_force', 'master_sim') and master_bag is not None))
    from ..domains import DomainBusyError, acquire, acquire_id, release, release_id

    domain_id = o.domain_id
    previous_holder = -1  # -1: an automatic lease
    if domain_id is None:
        domain_id = acquire()
    else:
        try:
            previous_holder = acquire_id(domain_id)
        except DomainBusyError as exc:
            raise RunError(f'--domain-id {domain_id}: {exc}') from None
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    tmp = Path(tempfile.mkdtemp(prefix='teleop_ndob_run_'))
    result = RunResult(ok=False, timing=timing, single_process=o.single_process, slave=o.slave,
                       master=o.master, executor=o.executor, domain_id=domain_id,
                       strict=o.strict, layout=layout, strict_rate=o.strict_rate)
    progress = Progress(not o.quiet)
    try:
        params_file = write_params_file(rig, tmp / 'params.yaml')
        signer = _add_auth(params_file, tmp, allow_external=o.allow_external_commanders,
                           slave_external=o.slave == 'external')
        result.params_file = str(params_file)
        bag = Path(o.record_dir).absolute() if o.record_dir is not None else tmp / 'bag'
        plan = RunPlan(nodes=nodes, master_bag=master_bag, tmp=tmp, params_file=params_file,
                       bag=bag, record=_record(rig, o), probe_domain=o.domain_id is not None,
                       signer=signer)
        # One signal handler from the first node to the last metric: a Ctrl-C while stopping
        # or analysing still gives a result (interrupted, exit 130), never a traceback.
        netem = (None if not (o.hosts == 'netns' and rig.link.netem) else
                 {'delay_ms': rig.link.delay_ms, 'jitter_ms': rig.link.jitter_ms,
                  'loss_pct': rig.link.loss_pct})
        with Signals() as sigs:
            try:  # --hosts netns: the two namespaces for the run (graph/netns.py)
                with two_hosts(o.hosts, netem=netem) as pair:
                    GraphRun(rig, result, progress, o,
                             dataclasses.replace(plan, hosts=pair)).run()
            except NetnsError as exc:
                raise RunError(str(exc)) from None
            if bag.exists() and sigs.received is None and result.wall_s > 0:
                if o.analyse is not None:
                    o.analyse(result, bag, rig, o.t_from_s)
                if result.timing == 'realtime':
                    add_realtime_figures(result, bag, rig)
                    if o.strict_rate is not None and result.ok:
                        why = strict_rate_error(result.realtime, o.strict_rate)
                        if why is not None:
                            result.ok, result.error = False, why
            if sigs.received is not None and result.interrupted is None:
                result.interrupted = signal.Signals(sigs.received).name
                result.error = f'interrupted by {result.interrupted} while stopping'
        result.bag_path = str(bag) if o.record_dir is not None else None
    finally:
        progress.end_line()
        shutil.rmtree(tmp, ignore_errors=True)
        if previous_holder < 0:
            release(domain_id)
        else:
            release_id(domain_id, previous_holder)
    return result


def _record(rig: RigParams, o: RunOptions) -> dict[str, str]:
    """The run record of the bag: the parameters, the command line, how the graph ran."""
    from ..run_record import run_record

    record = run_record(rig, scenario=o.scenario,
                        argv=o.argv if o.argv is not None else sys.argv,
                        timing=rig.common.timing, mode='graph', delay_steps=0,
                        source='teleop-ndob run')
    record.update({'layout': o.layout or 'per-node',
                   'slave': o.slave, 'home': str(o.home).lower(), 'master': o.master,
                   'executor': o.executor, 'hosts': o.hosts,
                   'package_version': __version__})
    return record


def _add_auth(params_file: Path, tmp: Path, *, allow_external: bool,
              slave_external: bool) -> Any:
    """A new run key in ``tmp`` (0600), its path in the params file (nodes/auth.py); the
    signer for the coordinator and a master replay, which re-tags the recording under this
    key (nodes/master_replay.py). An external slave driver tags nothing: its state is
    exempt."""
    from ..nodes import auth

    key_file = auth.new_key_file(tmp)
    exempt = [topics.SLAVE_STATE.name] if slave_external else []
    auth.add_to_params_file(params_file, key_file=key_file, allow_external=allow_external,
                            exempt=exempt)
    return auth.Signer(auth.read_key_file(key_file))
