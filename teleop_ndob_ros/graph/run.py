"""The run itself: :class:`GraphRun` starts the recorder, the coordinator and the nodes,
waits for the graph, steps (lockstep) or lets the nodes run (realtime), watches them, then
stops everything and closes the bag with the run's verdict.

:func:`~.runner.run_graph` builds one from its :class:`~.options.RunOptions` and a
:class:`RunPlan` (what it prepared: params file, key, bag path, run record).

Longer than 400 lines because it is one object: the state of one run (executor,
recorder, coordinator, processes, taps, the step being waited for) from the first node to
the closed bag, which every method reads and changes; split into modules, that state
would have to be passed around or shared as globals. The parts that need none of it are
already elsewhere (:mod:`.processes`, :mod:`.readiness`, :mod:`.console`, :mod:`.verdict`).
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import topics
from ..bag.errors import BagError
from ..bag.writer import RUN_RECORD_NAME
from ..core.grid import SampleGrid
from ..nodes import rt
from ..nodes.base import realtime_priority
from ..nodes.coordinator import CoordinatorNode, blame, chain
from ..nodes.security import security_requested
from ..params import NODE_NAMES, RigParams
from .calibrate import calibrate, missed_text, rate_record
from .console import LogRelay, Progress
from .layout import group_command, process_groups
from .options import RunOptions
from .placement import RunPlacement
from .processes import (
    STOPPED,
    NodeProcess,
    child_env,
    exit_description,
    own_cpu_s,
    proc_state,
    stop_processes,
)
from .readiness import (
    GRAPH_SETTLE_S,
    PROBE_S,
    UNNAMED,
    DiagnosticsTap,
    GraphCheck,
    RejoinWatch,
    other_rig,
    requirements,
)
from .result import RunResult
from .signals import Signals, make_executor
from .verdict import FAILED, RunFacts, StreamWatch, Thresholds, judge

#: how often the runner looks at its children, the step timeout and the clock (s).
POLL_S = 0.05
#: while a step is slow, check the graph's endpoints this often (s).
STALL_CHECK_S = 1.0
#: lockstep: wait at most this long after the last command for the recorder's last samples.
DRAIN_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class RunPlan:
    """What :func:`~.runner.run_graph` prepared for one run.

    :param nodes: the rig's nodes this run starts.
    :param master_bag: ``--master replay:BAG``'s bag, else None.
    :param tmp: the run's temporary directory (logs, key).
    :param params_file: the nodes' params file.
    :param bag: where the recorder writes.
    :param record: the run record (strings and JSON values) for the bag.
    :param probe_domain: an explicit domain id: look for another rig first.
    :param signer: the run key's signer (nodes/auth.py) for the coordinator.
    :param hosts: ``--hosts netns``: the two namespaces (graph/netns.py), else None.
    """

    nodes: tuple[str, ...]
    master_bag: str | None
    tmp: Path
    params_file: Path
    bag: Path
    record: dict[str, Any]
    probe_domain: bool
    signer: Any = None
    #: ``--hosts netns``: the run's :class:`~.netns.HostPair` (None: one host)
    hosts: Any = None


def _node_class(name: str) -> type:
    import importlib

    from ..nodes import NODE_CLASSES

    module, cls = NODE_CLASSES[name].split(':')
    return getattr(importlib.import_module(module), cls)  # type: ignore[no-any-return]


def _strings(record: dict[str, Any]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in record.items()}


class GraphRun:
    """One run of the graph into ``result`` (see the module docstring); call :meth:`run`."""

    def __init__(self, rig: RigParams, result: RunResult, progress: Progress,
                 options: RunOptions, plan: RunPlan) -> None:
        self.rig = rig
        self.result = result
        self.progress = progress
        self.options = options
        self.plan = plan
        self.thresholds = options.thresholds if options.thresholds is not None else Thresholds()
        self.lockstep = rig.common.timing == 'lockstep'
        self.diag_tap = DiagnosticsTap()
        self.relay = LogRelay(progress, skip={'coordinator', 'recorder', 'master_replay'})
        self.slave_watch = StreamWatch()
        self.go_ns: list[int] = []
        self.at_end: dict[str, dict[str, str]] = {}  # the nodes' statuses when stepping ended
        self.procs: list[NodeProcess] = []
        self.in_process: dict[str, Any] = {}
        self.coord: CoordinatorNode | None = None
        self.recorder: Any = None
        self.replay: Any = None
        self.check: GraphCheck | None = None
        self.rejoin: RejoinWatch | None = None
        self.sigs = Signals()
        self.ex: Any = None
        self.view: Any = None  # nodes.viewer.RunView: the 3-D scene, --view's server
        #: cpu_affinity auto: each process's CPUs (taken in :meth:`run`)
        self.placement = RunPlacement(rig.common, process_groups(
            result.layout, plan.nodes, network_sides=plan.hosts is not None))

    # -- the whole run ----------------------------------------------------------------------
    def run(self) -> None:
        """Start, wait for the graph, step, stop; the outcome goes into ``result``. In
        lockstep the whole rig (this thread, so every thread and process it starts) runs on
        ``common.lockstep_sched`` (:func:`~teleop_ndob_ros.nodes.rt.batch_scheduling`)."""
        with rt.batch_scheduling(self.rig.common.lockstep_sched if self.lockstep
                                 else 'normal') as sched:
            if self.lockstep:
                self.result.lockstep_sched = self.plan.record['lockstep_sched'] = sched
                if sched not in ('batch', 'normal'):
                    self.progress.line(f'run: warning: lockstep_sched batch: {sched}; the rig '
                                       'steps on the scheduling it had')
            self._run()

    def _run(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from ..nodes.security import RUN_ENCLAVE, security_requested

        self._place_cpus()
        self._runner_priority()
        ctx = Context()
        rclpy.init(context=ctx, domain_id=self.result.domain_id,
                   args=(['--ros-args', '--enclave', RUN_ENCLAVE] if security_requested()
                         else None),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.ex = make_executor(self.result.executor, ctx)
        with Signals() as self.sigs:
            try:
                self._go(ctx)
            except BagError as exc:
                self.result.ok = False
                self.result.error = f'recording failed: {exc}'
            finally:
                self._stop()
                with contextlib.suppress(Exception):
                    self.ex.shutdown()
                rclpy.try_shutdown(context=ctx)  # type: ignore[attr-defined]
                if self._rt_priority() > 0:  # a program that called run_graph goes on as it was
                    rt.set_normal()
                self.placement.restore()

    def _go(self, ctx: Any) -> None:
        if not self._start_view(ctx):
            return
        self._start_runner_nodes(ctx)
        assert self.coord is not None
        nodes = self.plan.nodes
        if self.plan.probe_domain and not self._probe_domain():
            return
        self._start_nodes(ctx)
        self.check = GraphCheck(
            self.coord, self.recorder,
            requirements(self.rig, slave=self.result.slave, master=self.result.master,
                         nodes=nodes),
            local_nodes=[self.coord, self.recorder, *self.in_process.values(),
                         *([self.replay] if self.replay else [])])
        self.check.remote = [n for p in self.procs for n in p.nodes]
        self.rejoin = RejoinWatch(self.check.reqs)
        self.check.reports = self.diag_tap.latest
        if not self._wait_graph({'coordinator': 1, 'recorder': 1, **dict.fromkeys(nodes, 1)}):
            return
        if not self.lockstep:
            self._calibrate(ctx)
        self.progress.say('graph complete; ' + ('stepping' if self.lockstep else 'go'))
        if not self.lockstep and self.result.slave == 'external':
            self.progress.say('the master starts at the first slave/joint_states '
                              'sample; nothing is commanded before it')
        if not self.lockstep:
            self._ready_for_realtime()
        cpu0 = self._cpu_now()
        self.coord.start()
        if self.replay is not None and not self.lockstep:
            self._start_replay()
        # realtime: the run starts at the published start time (REALTIME_START_LEAD_S on)
        go = self.coord.start_ros_ns if self.coord.start_ros_ns is not None else time.time_ns()
        self.slave_watch.start_ns = go
        self.go_ns.append(go)
        if self.options.on_started is not None:
            self.options.on_started({'domain_id': self.result.domain_id,
                                     'params_file': str(self.plan.params_file),
                                     'pids': dict(self.result.node_pids)})
        self._step()
        self.coord.stop()
        self.go_ns.append(time.time_ns())
        self.at_end.update(self.diag_tap.latest)
        self._measure(cpu0)
        if self.lockstep and self.result.ok:
            self._drain()

    def _start_view(self, ctx: Any) -> bool:
        """The 3-D scene (into the bag) and, with ``--view``, the Foxglove server; False
        (``result.error`` set) when it cannot start."""
        from ..nodes.viewer import RunView
        from ..view.server import ViewServerError

        torques = [k for k, n in (('d', 'slave_sim'), ('d_hat', 'ndob')) if n in self.plan.nodes]
        try:
            self.view = RunView(self.rig, port=self.options.view, context=ctx, torques=torques)
        except ViewServerError as exc:
            self.result.error = str(exc)
            return False
        if self.view.server is not None:
            self.progress.say(f'Foxglove: open connection {self.view.server.url}')
        return True

    def _start_runner_nodes(self, ctx: Any) -> None:
        """The recorder, the coordinator and a master replay: in the runner's executor."""
        from ..nodes.recorder import (
            RecordedTopic,
            RecorderConfig,
            RecorderNode,
            graph_topics,
            recorded_topic,
        )

        taps: dict[str, Any] = {topics.DIAGNOSTICS.name: self.diag_tap,
                                topics.ROSOUT.name: self.relay}
        if not self.lockstep:
            taps[topics.SLAVE_STATE.name] = self.slave_watch
        if self.view is not None:
            taps = self.view.taps(taps)
        recorded_topics = graph_topics()
        if not self.lockstep:  # the run's t = 0, for the metrics
            recorded_topics += (RecordedTopic(topics.RIG_START.name,
                                              topics.RIG_START.type_name, True, 1),)
        recorder = self.recorder = RecorderNode(
            RecorderConfig(out_dir=str(self.plan.bag), topics=(
                *recorded_topics, recorded_topic(topics.ROSOUT, transient_local=True)),
                overwrite=self.options.overwrite, clock='sim' if self.lockstep else 'ros'),
            run_record=self.plan.record, taps=taps, context=ctx)
        if self.view is not None:
            self.view.record_into(recorder.writer)
        self.ex.add_node(recorder)
        cmd_topic = '/' + topics.SLAVE_COMMAND.name

        def recorded() -> int:
            c = recorder.counters().get(cmd_topic)
            return c.received if c is not None else 0

        self.coord = CoordinatorNode(self.rig, context=ctx, recorded=recorded,
                                     gate_estimate='ndob' in self.plan.nodes,
                                     signer=self.plan.signer,
                                     abort_if=lambda: recorder.write_error is not None)
        self.coord.recorder_counters = recorder.counters
        self.ex.add_node(self.coord)
        if self.plan.master_bag is not None:
            from ..nodes.master_replay import make_master_replay

            self.replay = make_master_replay(self.plan.master_bag,
                                             timing=self.rig.common.timing, context=ctx,
                                             signer=self.plan.signer)
            self.ex.add_node(self.replay)

    def _start_nodes(self, ctx: Any) -> None:
        """The rig's nodes: in this executor (``single_process``) or one process each."""
        result, plan = self.result, self.plan
        if result.single_process:
            self.relay.skip.update(plan.nodes)
            for name in plan.nodes:
                node = _node_class(name)(
                    context=ctx, cli_args=['--ros-args', '--params-file', str(plan.params_file)])
                self.in_process[name] = node
                self.ex.add_node(node)
                result.node_exit_codes[name] = None
            # the nodes' process is this one: realtime priority for it (nodes/rt.py)
            realtime_priority(list(self.in_process.values()))
        else:
            env = child_env(result.domain_id, plan.tmp / 'logs')
            if self._rt_priority() > 0:  # taken before rclpy starts a thread (nodes/rt.py)
                env[rt.RT_PRIORITY_ENV] = str(self._rt_priority())
            if plan.hosts is not None:  # two hosts (graph/netns.py): Fast DDS over the veth
                from .netns import dds_env

                env = dds_env(env)
            (plan.tmp / 'logs').mkdir(exist_ok=True)
            network = plan.hosts is not None
            for group in process_groups(result.layout, plan.nodes, network_sides=network):
                argv = group_command(group, plan.params_file, security=security_requested())
                if plan.hosts is not None:  # every node of a group is on one network side
                    argv = plan.hosts.wrap(group.nodes[0], argv)
                p = NodeProcess(group.name, argv, self.placement.env(group.name, env),
                                plan.tmp / f'{group.name}.log', group)
                self.procs.append(p)
                result.node_pids.update(dict.fromkeys(group.nodes, p.pid))
        c = self.rig.common
        where = {'single': 'in this process', 'per-node': 'in their own processes',
                 'sides': 'in two processes (robot side, controller side)'}[result.layout]
        self.progress.say(f'{len(plan.nodes)} nodes {where}, domain {result.domain_id}, '
                          f'{c.timing}, {c.duration_s:g} s at {c.rate_hz:g} Hz')
        for p in self.procs:
            for n in p.nodes:
                self.progress.say(f'{n}: pid {p.pid}')
        self.progress.say(f'params file {plan.params_file}')
        if (placed := self.placement.describe()) is not None:
            self.progress.say(placed)

    def _rt_priority(self) -> int:
        return rt.node_priority(self.rig.common)

    def _place_cpus(self) -> None:
        """``cpu_affinity: auto``: the runner's own CPUs (:mod:`.placement`), taken before
        its context starts a thread."""
        why = self.placement.take()
        if why is not None:
            self.progress.line(f'run: warning: cpu_affinity auto: the runner kept its CPUs '
                               f'({why})')

    def _runner_priority(self) -> None:
        why = rt.take_runner_priority(self.rig.common)
        if why is not None:
            self.progress.line(f'run: warning: {why}')

    def _cpu_now(self) -> dict[str, float]:
        cpu = {p.name: c for p in self.procs if (c := p.cpu_s()) is not None}
        cpu['runner'] = own_cpu_s()
        return cpu

    def _measure(self, cpu0: dict[str, float]) -> None:
        """Wall and sim time, steps, rates and CPU shares of the stepping, into ``result``."""
        coord, result = self.coord, self.result
        assert coord is not None
        t_end = time.monotonic()
        started = coord.started_at if coord.started_at is not None else t_end
        result.wall_s = (coord.finished_at or t_end) - started
        result.sim_s = coord.sim_elapsed_s()
        result.steps = coord.commands
        result.recorder_wait_s = coord.paused_s
        if result.wall_s > 0:
            result.steps_per_s = result.steps / result.wall_s
            result.real_time_factor = result.sim_s / result.wall_s
        for p in self.procs:
            c = p.cpu_s()
            if c is not None and p.name in cpu0 and result.wall_s > 0:
                result.cpu_pct[p.name] = 100.0 * (c - cpu0[p.name]) / result.wall_s
        if result.wall_s > 0:
            result.cpu_pct['runner'] = 100.0 * (own_cpu_s() - cpu0['runner']) / result.wall_s

    def _stop(self) -> None:
        """Stop the children, destroy the runner's nodes, close the bag with the verdict."""
        result, ex = self.result, self.ex
        self.progress.end_line()
        stop_processes(self.procs)
        if self.view is not None:
            self.view.close()  # the server stops with the run, on every path
        for p in self.procs:
            result.node_exit_codes.update(dict.fromkeys(p.nodes, p.poll()))
        for node in [*self.in_process.values(), self.replay]:
            if node is not None:
                with contextlib.suppress(Exception):
                    ex.remove_node(node)
                    node.destroy_node()
        recorder = self.recorder
        if recorder is not None:
            with contextlib.suppress(Exception):
                ex.remove_node(recorder)

            def final_records() -> dict[str, dict[str, str]]:
                self._note_write_error()
                if not self.go_ns:  # never started stepping: nothing to judge
                    return {}
                if not self.lockstep:  # the slave's final count of its periods
                    self.plan.record.update(rate_record(None, self.diag_tap.latest))
                self._judge()
                assert result.verdict is not None
                return {RUN_RECORD_NAME: {**_strings(self.plan.record),
                                          **result.verdict.as_record()}}
            recorder.close(final_records)  # the bag: complete and valid
            recorder.destroy_node()
            self._note_write_error()
        if self.coord is not None:
            with contextlib.suppress(Exception):
                ex.remove_node(self.coord)
                self.coord.destroy_node()  # type: ignore[no-untyped-call]

    def _note_write_error(self) -> None:
        if self.recorder.write_error is not None and self.result.error is None:
            self.result.ok = False
            self.result.error = f'recording failed: {self.recorder.write_error}'

    # -- the verdict ------------------------------------------------------------------------
    def _judge(self) -> None:
        """The verdict (:mod:`.verdict`) of the run, into ``result``."""
        result, recorder = self.result, self.recorder
        c = self.rig.common
        planned = SampleGrid.of(c.rate_hz, c.duration_s).steps + (1 if self.lockstep else 0)
        if not self.lockstep:
            # Realtime: the TTC commands once per slave sample (docs/real-slave.md), so the
            # plan is the slave's samples: a driver at its own rate, or a late one, is no
            # short run, and periods a busy machine missed are a rate problem the realtime
            # figures report. A slave stream that stopped is its own finding (slave_stopped).
            state = recorder.counters().get('/' + topics.SLAVE_STATE.name)
            if state is not None:
                planned = min(planned, state.recorded)
        go_ns = self.go_ns
        facts = RunFacts(
            timing=c.timing, planned_commands=planned,
            diagnostics=dict(self.diag_tap.latest),
            recorded={k: v.recorded for k, v in recorder.counters().items()},
            error=result.error, slave_watch=self.slave_watch, go_ns=go_ns[0],
            end_ns=go_ns[1] if len(go_ns) > 1 else None,
            state_timeout_s=self.rig.ttc.state_timeout_s,
            interrupted=result.interrupted is not None,
            watchdog_diagnostics=self.at_end if self.at_end else None,
            restarted=frozenset(result.restarted), rejoined=dict(result.rejoined))
        result.verdict = verdict = judge(facts, self.thresholds)
        for node, vals in facts.diagnostics.items():
            counts = {k: int(x) for k, x in vals.items()
                      if k.startswith(('published.', 'received.')) and x.isdigit()}
            if counts:
                result.traffic[node] = counts
        result.traffic['recorder'] = {k.lstrip('/'): n for k, n in facts.recorded.items()}
        if result.ok and verdict.status == FAILED:
            result.ok = False
            first = next(f for f in verdict.findings if f.severity == FAILED)
            result.error = first.message
            result.failed_node = next((f.node for f in verdict.findings
                                       if f.severity == FAILED and f.node), None)

    # -- before stepping --------------------------------------------------------------------
    def _interrupted(self, when: str) -> bool:
        """A signal arrived: the result says so (``when`` ends the message)."""
        if self.sigs.received is None:
            return False
        self.result.interrupted = signal.Signals(self.sigs.received).name
        self.result.error = f'interrupted by {self.result.interrupted} {when}'
        return True

    def _probe_domain(self) -> bool:
        """An explicit domain id: look for another rig for :data:`PROBE_S` before any node
        starts (discovery takes 0.4-2.5 s); False (and the error set) if there is one."""
        deadline = time.monotonic() + PROBE_S
        found: str | None = None
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=POLL_S)
            if self._interrupted('before the graph was up'):
                return False
            found = other_rig(self.coord, {'coordinator': 1, 'recorder': 1,
                                           **dict.fromkeys(self.plan.nodes, 0)})
            if found is not None and UNNAMED not in found:
                break  # else wait for its name, until the deadline
        if found is not None:
            self.result.error = (f'refusing to start: domain {self.result.domain_id} has '
                                 f'another rig: {found}')
            return False
        return True

    def _wait_graph(self, own: dict[str, int]) -> bool:
        check, result = self.check, self.result
        assert check is not None
        timeout_s = self.options.graph_timeout_s
        deadline = time.monotonic() + timeout_s
        fewest = sys.maxsize  # the fewest missing endpoints so far
        next_check = 0.0
        complete_since: float | None = None
        # Between two other processes the runner sees a pair's match in the publisher's own
        # report (GraphCheck.remote); only an external driver's publishers, which report
        # nothing, get a margin instead.
        settle_s = GRAPH_SETTLE_S if result.slave == 'external' else 0.0
        while True:
            self.ex.spin_once(timeout_sec=POLL_S)
            now = time.monotonic()
            if now < next_check:
                continue
            next_check = now + POLL_S
            if self._interrupted('before the graph was up'):
                return False
            if not self._check_nodes(None, allow_restart=False):
                return False
            other = other_rig(check.coord, own)
            if other is not None:
                result.error = (f'refusing to start: domain {result.domain_id} has another '
                                f'rig: {other}')
                return False
            missing = check.missing()
            if len(missing) < fewest:
                # A slow machine is no failure: the wait fails only when the graph made no
                # progress (one more endpoint matched) for timeout_s.
                fewest = len(missing)
                deadline = now + timeout_s
            if missing:
                complete_since = None
            elif complete_since is None:
                complete_since = now
            if complete_since is not None and now - complete_since >= settle_s:
                return True
            if now > deadline:
                result.error = (f'the graph did not come up: nothing more matched for '
                                f'{timeout_s:g} s: ' + '; '.join(missing))
                self._blame_missing(missing)
                return False

    def _calibrate(self, ctx: Any) -> None:
        """Realtime: measure what the machine holds now; one line if the rate will be
        missed; the progress line then shows the missed periods live (:mod:`.calibrate`)."""
        result = self.result
        cal = calibrate(ctx, executor_kind=result.executor, layout=result.layout,
                        rate_hz=self.rig.common.rate_hz)
        result.calibration = cal.as_dict()
        self.plan.record.update(rate_record(cal, {}))
        advice = cal.advice()
        if advice is not None:
            if self._rt_priority() > 0:  # the check's constants are the normal scheduler's
                advice += (f' (estimated for the normal scheduler; at SCHED_FIFO '
                           f'{self._rt_priority()} the rig may hold more: docs/performance.md, '
                           '"Realtime priority")')
            self.progress.line(f'run: warning: {advice}')
        self.progress.extra = lambda: missed_text(self.diag_tap.latest)

    def _start_replay(self) -> None:
        """Realtime ``--master replay:BAG``: the replay starts at the rig's start time, as
        the rig's own nodes do (the coordinator's ``REALTIME_START_LEAD_S`` on)."""
        assert self.coord is not None and self.coord.started_at is not None
        while time.monotonic() < self.coord.started_at:
            self.ex.spin_once(timeout_sec=max(0.0, min(
                POLL_S, self.coord.started_at - time.monotonic())))
        self.replay.start()

    def _ready_for_realtime(self) -> None:
        """Realtime, just before the go: the start-up's lazy work done now, not on the first
        periods. The 3-D scene's serializers are generated (rosbags does it at a type's
        first message: 120 ms of the recorder's taps holding the GIL, the first 10-15
        periods lost at 125 Hz, measured), and the runner's garbage frozen and its GIL
        switch interval shortened (:func:`~..nodes.timing.prepare_realtime_process`)."""
        from ..nodes.timing import prepare_realtime_process

        if self.view is not None:
            self.view.scene.warm_up()
        prepare_realtime_process()
        if self.placement.children:  # every thread of every process, as the kernel has it
            actual, wrong = self.placement.read_back((p.name, p.pid) for p in self.procs)
            self.result.cpu_affinity = actual
            self.plan.record['cpu_affinity'] = self.placement.record_text(actual)
            for line in wrong:
                self.progress.line(f'run: warning: cpu_affinity auto: {line}')

    def _blame_missing(self, missing: list[str]) -> None:
        first = missing[0].split(' ', 1)[0]
        self.result.failed_node = first if first in NODE_NAMES else None

    # -- stepping ---------------------------------------------------------------------------
    def _check_nodes(self, sim_t: float | None, *, allow_restart: bool) -> bool:
        """False (and the error set) if a node died / stopped on a fatal error."""
        result = self.result
        for p in self.procs:
            rc = p.poll()
            if rc is None or p.nodes[0] in result.node_exit_codes:
                continue
            result.node_exit_codes.update(dict.fromkeys(p.nodes, rc))
            at = f' at sim t = {sim_t:.3f} s' if sim_t is not None else ' during start-up'
            msg = f'{p.group.describe()} (pid {p.pid}) {exit_description(rc)}{at}'
            if allow_restart:
                result.restarted.extend(p.nodes)
                if self.rejoin is not None:
                    for node in p.nodes:
                        self.rejoin.exited(node, time.time_ns())
                print(f'run: {msg}; --allow-restart: going on (restart it on domain '
                      f'{result.domain_id} with --params-file {result.params_file})',
                      file=sys.stderr, flush=True)
                continue
            print(f'run: {msg}; stopping the other nodes', file=sys.stderr, flush=True)
            tail = p.log_tail()
            result.error = msg + (f'; its last output:\n{tail}' if tail else '')
            result.failed_node = p.nodes[0] if len(p.nodes) == 1 else p.name
            result.detect_s = time.monotonic() - (p.exited_at or time.monotonic())
            return False
        for name, node in self.in_process.items():
            fatal = getattr(node, 'fatal_error', None)
            if fatal is not None:
                result.error = f'node {name} stopped on a fatal error: {fatal}'
                result.failed_node = name
                return False
        return True

    def _step(self) -> None:
        coord, recorder, result = self.coord, self.recorder, self.result
        assert coord is not None
        slow_k = -1            # the last step reported as slow
        next_graph_check = [0.0]
        # The executor dispatches callbacks in its own loop (C++ for the EventsExecutor) and
        # returns every POLL_S for the checks below: one return to Python per poll, not per
        # callback.
        while not coord.done:
            self.ex.spin_until_future_complete(coord.poll_future(POLL_S), timeout_sec=POLL_S)
            now = time.monotonic()
            if self._interrupted(f'at sim t = {coord.sim_elapsed_s(now):.3f} s'):
                return
            if not self._check_nodes(coord.sim_elapsed_s(now),
                                     allow_restart=self.options.allow_restart):
                return
            if self.rejoin is not None and self.rejoin.waiting:
                self._note_rejoined()
            if recorder.write_error is not None:  # disk full: stop at the first write error
                result.error = (f'recording failed at sim t = {coord.sim_elapsed_s(now):.3f} '
                                f's: {recorder.write_error}')
                return
            self.progress.note = ''
            if coord.stalled(now, self.options.step_timeout_s):
                # Slow is not dead: a step waits as long as every node lives and the graph
                # holds.
                waiting = self._slow_step(now, next_graph_check)
                if waiting is None:
                    return
                if coord.k != slow_k:
                    slow_k = coord.k
                    result.slow_steps += 1
                waited = now - (coord.last_progress or now)
                self.progress.note = f'step {coord.k} slow: {waited:.1f} s waiting for {waiting}'
            coord.poll(now)
            if self.options.on_poll is not None:
                self.options.on_poll(coord)
            self.progress.update(now, coord, coord.commands)
        if recorder.write_error is not None:
            result.error = (f'recording failed at sim t = {coord.sim_elapsed_s():.3f} s: '
                            f'{recorder.write_error}')
            return
        result.ok = True

    def _note_rejoined(self) -> None:
        """Say when a restarted node is recorded again (stderr, the result's ``rejoined``)."""
        assert self.rejoin is not None
        for node, tps, s in self.rejoin.back(self.recorder.counters(), time.time_ns()):
            self.result.rejoined[node] = round(s, 3)
            print(f'run: {node} is back: the recording has its '
                  f'{", ".join(t.lstrip("/") for t in tps)} again, {s:.1f} s after it exited',
                  file=sys.stderr, flush=True)

    def _slow_step(self, now: float, next_graph_check: list[float]) -> str | None:
        """A step past the step timeout: what it waits for, or None (and the error set)
        when it never will (the recorder's threads stopped, a node is stopped, the graph
        broke). ``next_graph_check`` holds when to look at the graph next."""
        coord, recorder, result = self.coord, self.recorder, self.result
        assert coord is not None and self.check is not None
        waited = now - (coord.last_progress or now)
        t = coord.grid.t_of(coord.k)
        if coord.paused:
            if not recorder.alive:
                result.error = (f'lockstep step {coord.k} (sim t = {t:.3f} s): the '
                                "recorder's threads stopped")
                result.failed_node = 'recorder'
                return None
            return 'the recorder'
        counts = {name: c.received for name, c in recorder.counters().items()}
        # the recorder counts outsiders' messages too; the coordinator only the rig's
        counts['/' + topics.SLAVE_COMMAND.name] = coord.commands
        node, topic = blame(counts, coord.k, chain(
            slave=result.slave, master=result.master, link='link' in self.plan.nodes,
            feedback=self.rig.master_sim.feedback.enabled))
        waiting = f'{node} ({topic}: {counts.get("/" + topic, 0)} of {coord.k + 1})'
        if coord.rejected:
            reasons = ', '.join(f'{r}: {n}' for r, n in sorted(coord.rejected.items()))
            waiting += (f'; messages on {topics.SLAVE_COMMAND.name} not from the rig '
                        f'were ignored ({reasons})')
        grid = coord.grid
        refused = self.diag_tap.refusal_since(node, grid.start_ns + (coord.k - 1) * grid.period_ns)
        if refused is not None:
            result.error = (f'lockstep step {coord.k} (sim t = {t:.3f} s) cannot complete: '
                            f'{refused}; in lockstep that sample is sent once, so the step '
                            f'would wait for ever (waiting for {waiting})')
            result.failed_node = node
            return None
        stopped = [(p, st) for p in self.procs if (st := proc_state(p.pid)) in STOPPED]
        if stopped:
            p, st = stopped[0]
            result.error = (f'lockstep step {coord.k} (sim t = {t:.3f} s) stalled '
                            f'for {waited:.1f} s: {p.group.describe()} (pid {p.pid}) is '
                            f'stopped (/proc state {st}: SIGSTOP or a debugger); '
                            f'waiting for {waiting}')
            result.failed_node = p.nodes[0] if len(p.nodes) == 1 else p.name
            return None
        if now >= next_graph_check[0]:
            next_graph_check[0] = now + STALL_CHECK_S
            missing = self.check.missing()
            if missing:
                result.error = (f'lockstep step {coord.k} (sim t = {t:.3f} s) '
                                f'stalled for {waited:.1f} s: the graph broke: '
                                + '; '.join(missing))
                self._blame_missing(missing)
                return None
        return waiting

    def _drain(self) -> None:
        """Lockstep: wait until the recorder holds sample N of every chain topic."""
        coord, recorder, result = self.coord, self.recorder, self.result
        assert coord is not None
        want = coord.N + 1
        names = ['/' + t.name for t, _ in chain(
            slave=result.slave, master=result.master, link='link' in self.plan.nodes,
            feedback=self.rig.master_sim.feedback.enabled)]
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        while time.monotonic() < deadline:
            c = recorder.counters()
            if all(c[n].received >= want for n in names if n in c):
                return
            self.ex.spin_once(timeout_sec=0.01)
        c = recorder.counters()
        short = {n: c[n].received for n in names if n in c and c[n].received < want}
        result.ok = False
        result.error = (f'the recorder did not receive every sample of the run: {short} of '
                        f'{want}')
