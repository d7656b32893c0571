"""Faults of a running graph, through the ``teleop-ndob run`` command: a node killed or stopped
mid-run, SIGINT/SIGTERM to the run, a node restarted by hand (``--allow-restart``), and a few
seconds of realtime tracking.

Every wait is a condition with a timeout (a line on the run's stderr, a process exit)."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from teleop_ndob_ros import topics
from teleop_ndob_ros.analysis.run_metrics import analyse_run
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import default_config_path, load_rig
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.scenario import loop_setup, result_metrics

pytestmark = pytest.mark.ros

#: the watchdog and the TTC's stale-input stop act within their timeouts plus this (s).
WATCHDOG_SLACK_S = 0.5
#: the restart test's slave_sim.watchdog_damping_Nms_per_rad
DAMPING = (50.0, 50.0)
#: only a guard against a hang: how soon a fault is detected and the run exits is a figure
#: of the machine (printed; measured 50-75 ms and 2-4 s on the quiet 2-core host, ten times
#: that under load), not a pass/fail bound
HANG_S = 180.0


class RunCommand:
    """``teleop-ndob run ...`` as a child process; its stderr lines in a queue."""

    def __init__(self, *args: str, domain_id: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'teleop_ndob_ros.cli', 'run', '--domain-id',
             str(domain_id), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, 'PYTHONUNBUFFERED': '1'})
        self.lines: list[str] = []
        self._q: queue.Queue[tuple[float, str | None]] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.pids: dict[str, int] = {}
        self.params_file = ''

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._q.put((time.monotonic(), line.rstrip('\n')))
        self._q.put((time.monotonic(), None))

    def wait_line(self, pattern: str, timeout_s: float) -> tuple[float, re.Match[str]]:
        """The (arrival time, match) of the next stderr line matching ``pattern``."""
        deadline = time.monotonic() + timeout_s
        rx = re.compile(pattern)
        while True:
            try:
                t, line = self._q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f'no stderr line matching {pattern!r} within '
                                     f'{timeout_s} s; got:\n' + '\n'.join(self.lines)) from None
            if line is None:
                raise AssertionError(f'run exited before a line matching {pattern!r}:\n'
                                     + '\n'.join(self.lines))
            self.lines.append(line)
            if m := re.match(r'run: (\w+): pid (\d+)', line):
                self.pids[m[1]] = int(m[2])
            if m := re.match(r'run: params file (\S+)', line):
                self.params_file = m[1]
            if m := rx.search(line):
                return t, m

    def wait_running(self, sim_s: float, timeout_s: float = HANG_S) -> None:
        """Until the graph is up and the progress shows at least ``sim_s`` of sim time."""
        self.wait_line(r'graph complete', timeout_s)
        deadline = time.monotonic() + timeout_s
        while True:
            _, m = self.wait_line(r'sim\s+([\d.]+) /', max(0.1, deadline - time.monotonic()))
            if float(m[1]) >= sim_s:
                return

    def finish(self, timeout_s: float) -> tuple[int, str, str]:
        """Wait for the exit; (status, stdout, all stderr)."""
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError('run did not exit in time:\n' + '\n'.join(self.lines)
                                 ) from None
        assert self.proc.stdout is not None
        out = self.proc.stdout.read()
        while True:
            _, line = self._q.get(timeout=5)
            if line is None:
                break
            self.lines.append(line)
        return rc, out, '\n'.join(self.lines)


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def _assert_no_orphans(pids: dict[str, int]) -> None:
    assert pids, 'no node pids were reported'
    alive = {n: p for n, p in pids.items() if _alive(p)}
    assert not alive, f'node processes outlived the run: {alive}'


def _assert_bag_readable(bag: Path) -> int:
    with BagReader(bag) as r:
        assert not r.incomplete, r.problems
        s = r.joint_states(topics.SLAVE_STATE.name)
        assert len(s.t_ns) > 0
        assert (np.diff(s.stamp_ns) > 0).all()
        return len(s.t_ns)


@pytest.mark.parametrize(('timing', 'node'), [
    ('lockstep', 'ttc'), ('lockstep', 'human_force'),
    ('realtime', 'slave_sim'), ('realtime', 'ndob')])
def test_killed_node_ends_the_run_naming_it(timing: str, node: str, tmp_path: Path,
                                            domain_id: int) -> None:
    bag = tmp_path / 'bag'
    rate = ('--rate', '200') if timing == 'realtime' else ()  # a rate a busy host holds
    # one process per node: the killed process is that node alone
    run = RunCommand('--timing', timing, '--layout', 'per-node', *rate, '--duration', '60',
                     '--record', str(bag), domain_id=domain_id)
    run.wait_running(0.5)
    t_kill = time.monotonic()
    os.kill(run.pids[node], signal.SIGKILL)
    t_seen, _ = run.wait_line(rf'node {node} \(pid \d+\) killed by SIGKILL', HANG_S)
    rc, _, err = run.finish(HANG_S)
    t_exit = time.monotonic()
    assert rc == 1, err
    assert f'error: node {node}' in err
    _assert_no_orphans(run.pids)
    # how many samples came before the kill depends on how fast the machine ran; that the
    # bag holds them, readable and in order, does not
    assert _assert_bag_readable(bag) > 0
    print(f'\n{timing} kill {node}: detected after {1e3 * (t_seen - t_kill):.0f} ms, '
          f'run exited after {t_exit - t_kill:.2f} s')


def test_lockstep_node_that_is_stopped_fails_the_step_naming_it(tmp_path: Path,
                                                                 domain_id: int) -> None:
    # A slow step is not fatal (issue 12.3); a stopped node (SIGSTOP, /proc state T) is.
    run = RunCommand('--duration', '60', '--step-timeout', '1', '--record',
                     str(tmp_path / 'bag'), domain_id=domain_id)
    run.wait_running(0.5)
    pid = run.pids['master_sim']
    os.kill(pid, signal.SIGSTOP)
    rc, _, err = run.finish(HANG_S)
    assert rc == 1, err
    # stopped between its two publishes of a step, it owes the state, else the next
    # step's acceleration: which one depends on where the signal lands
    assert re.search(rf'error: lockstep step \d+ .* stalled for [\d.]+ s: node master_sim '
                     rf'\(pid {pid}\) is stopped \(/proc state T.*waiting for master_sim '
                     r'\(master/joint_(accelerations|states)', err), err
    _assert_no_orphans(run.pids)
    _assert_bag_readable(tmp_path / 'bag')


@pytest.mark.parametrize(('sig', 'status'), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_to_run_stops_cleanly_with_a_complete_bag(sig: int, status: int,
                                                         tmp_path: Path,
                                                         domain_id: int) -> None:
    bag = tmp_path / 'bag'
    run = RunCommand('--duration', '60', '--record', str(bag), '--json',
                     domain_id=domain_id)
    run.wait_running(0.5)
    run.proc.send_signal(sig)
    rc, out, err = run.finish(HANG_S)
    assert rc == status, err
    assert f'interrupted by {signal.Signals(sig).name}' in err
    _assert_no_orphans(run.pids)
    assert (bag / 'metadata.yaml').is_file()
    n = _assert_bag_readable(bag)
    result = json.loads(out)
    assert result['interrupted'] == signal.Signals(sig).name
    assert result['steps'] >= 100 and n >= 100


def test_realtime_tracks_within_a_loose_bound(domain_id: int) -> None:
    # A rate a busy host holds; the achieved rate is the bench's business, not a pass/fail.
    rig = load_rig(None, 'paper', {'common': {'duration_s': 4.0, 't_from_s': 1.0,
                                              'timing': 'realtime', 'rate_hz': 200.0}})
    res = run_graph(rig, domain_id=domain_id, quiet=True, analyse=analyse_run)
    assert res.ok, res.error
    assert res.metrics is not None, res.metrics_error
    offline = result_metrics(rig, simulate_discrete(loop_setup(rig)), scenario='paper')
    got = np.array(res.metrics['tracking_rms_rad'])
    want = np.array(offline['tracking_rms_rad'])
    rt = res.realtime
    assert rt is not None and rt['commands'] > 0, rt
    assert np.isfinite(got).all(), got
    # Tracking is the paper's only where this machine held the rate: few missed periods,
    # commands within two periods of the state, no watchdog. A loaded host that did not is
    # shown in the figures the run reports (asserted present above), not failed.
    period_us = 1e6 / rig.common.rate_hz
    held = (rt['missed_pct'] is not None and rt['missed_pct'] <= 1.0
            and rt['latency_p99_us'] is not None and rt['latency_p99_us'] <= 2 * period_us
            and not (res.verdict is not None and res.verdict.watchdog_trips))
    if held:
        assert (got < 3 * want).all(), (got, want, rt)
    print(f'\nrealtime 4 s (rate held: {held}): tracking RMS {got} rad vs offline {want}; {rt}')


def _wait_for_commands(domain_id: int, *, after_ns: int, n: int) -> None:
    """Until ttc's command publisher is matched with every subscription on the graph (the
    recorder's among them: its own discovery of a restarted ttc can lag this listener's by
    seconds), and then ``n`` more commands published after ``after_ns`` (ROS time) reached a
    listener on the run's domain."""
    import rclpy
    from conftest import wait_for
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64MultiArray

    from teleop_ndob_ros.nodes.qos import sub_qos

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('restart_watch', context=ctx, start_parameter_services=False)
    got: list[int] = []
    node.create_subscription(Float64MultiArray, topics.SLAVE_COMMAND.name,
                             lambda _d: got.append(time.time_ns()),
                             sub_qos(topics.SLAVE_COMMAND), raw=True)
    key = f'matched.{topics.SLAVE_COMMAND.name}'
    matched: list[int] = [0]

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == 'ttc':
                vals = {kv.key: kv.value for kv in st.values}
                if vals.get(key, '').isdigit():
                    matched[0] = int(vals[key])
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, on_diag,
                             sub_qos(topics.DIAGNOSTICS))
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    spin = lambda s: ex.spin_once(timeout_sec=s)  # noqa: E731
    try:
        wait_for(lambda: sum(t > after_ns for t in got) > 0, HANG_S,
                 what='a command after the restart', spin=spin)
        cmd = node.resolve_topic_name(topics.SLAVE_COMMAND.name)
        wait_for(lambda: matched[0] >= node.count_subscribers(cmd) > 0, HANG_S,
                 what="ttc's commands matched with every subscription", spin=spin)
        since = len(got)
        wait_for(lambda: len(got) - since >= n, HANG_S, what=f'{n} commands more',
                 spin=spin)
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.slow
@pytest.mark.parametrize('node', ['ndob', 'ttc'])
def test_realtime_node_restarted_by_hand_recovers(node: str, tmp_path: Path,
                                                  domain_id: int) -> None:
    # While the controller is away the slave has only its watchdog: with zero damping the
    # 30 kg arm falls and spins up without bound (its state soon exceeds what the TTC
    # accepts); a braking watchdog, as a real driver needs, keeps it recoverable.
    config = tmp_path / 'teleop.yaml'
    data = yaml.safe_load(default_config_path().read_text())
    data['slave_sim']['ros__parameters']['watchdog_damping_Nms_per_rad'] = list(DAMPING)
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    bag = tmp_path / 'bag'
    # A restart may cost a few rejected inputs while the new node starts, and the outage
    # lasts as long as the host takes to start a process (seconds under load): the
    # verdict's reject and command shares are not what this test is about.
    run = RunCommand('--config', str(config), '--timing', 'realtime', '--rate', '200',
                     '--layout', 'per-node', '--duration', '600',
                     '--t-from', '1', '--allow-restart', '--record', str(bag),
                     '--max-reject-share', '1', '--min-samples-share', '0',
                     domain_id=domain_id)
    run.wait_running(1.5)
    t_kill_wall = time.time_ns()
    t_kill = time.monotonic()
    os.kill(run.pids[node], signal.SIGKILL)
    t_seen, _ = run.wait_line(rf'node {node} .* killed by SIGKILL.*--allow-restart', HANG_S)
    t_restart_wall = time.time_ns()
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    again = subprocess.Popen([sys.executable, '-m', f'teleop_ndob_ros.nodes.{node}',
                              '--ros-args', '--params-file', run.params_file], env=env,
                             stdout=subprocess.DEVNULL, stderr=open(tmp_path / 'again.log', 'w'))  # noqa: SIM115
    try:
        # The run goes on until its recorder has the new node's streams (however long the
        # host takes to start the process; the recorder discovers it on its own, later than
        # other subscribers under load: the run says when), and then until 40 more commands
        # flowed; then Ctrl-C ends it.
        _, back = run.wait_line(rf'run: {node} is back: the recording has its (.*) again, '
                                r'([0-9.]+) s after it exited', HANG_S)
        _wait_for_commands(domain_id, after_ns=t_restart_wall, n=40)
        run.proc.send_signal(signal.SIGINT)
        rc, _, err = run.finish(HANG_S)
    finally:
        again.send_signal(signal.SIGINT)
        again.wait(60)
    assert rc == 130, err
    _assert_no_orphans(run.pids)
    published = {topics.SLAVE_COMMAND.name} if node == 'ttc' else {
        topics.DISTURBANCE_ESTIMATE.name}
    assert set(back.group(1).split(', ')) == published, back.group(0)
    assert re.search(rf'degraded: {node} exited during the run \(--allow-restart\), recorded '
                     r'again [0-9.]+ s after it exited', err), err
    with BagReader(bag) as r:
        # when ttc sent each command (the DDS source time, ttc's ROS clock): a recorder a
        # loaded host delays does not move it
        cmd_t = r.float64_arrays(topics.SLAVE_COMMAND.name).publish_time_ns
        state = r.joint_states(topics.SLAVE_STATE.name)
    # Found by its cause: commands stop at the kill (no ttc, or no estimate to command on)
    # and flow again once the restarted node is up: the last one before the restart and the
    # first one after it bound the outage.
    before, after = cmd_t[cmd_t <= t_restart_wall], cmd_t[cmd_t > t_restart_wall]
    assert before.size > 20, f'{before.size} commands before the restart'
    assert after.size > 0, 'no command after the restart'
    last, first = int(before[-1]), int(after[0])
    rig = load_rig(None, 'paper')
    stopped_s = (last - t_kill_wall) / 1e9
    recovery_s = (first - t_restart_wall) / 1e9
    # slave_sim's watchdog: the first state after the last command whose effort is the
    # watchdog torque -D qdot, qdot of the sample before (effort = torque of the last period)
    wd = np.zeros(len(state.t_ns), dtype=bool)
    wd[1:] = np.isclose(state.effort[1:], -np.array(DAMPING) * state.velocity[:-1],
                        rtol=1e-9, atol=1e-9).all(axis=1)
    wd &= state.stamp_ns > last
    watchdog_s = (state.stamp_ns[wd][0] - last) / 1e9 if wd.any() else float('nan')
    print(f'\nrealtime restart {node}: death detected after {1e3 * (t_seen - t_kill):.0f} ms; '
          f'last command {1e3 * stopped_s:.0f} ms after the kill; watchdog torque '
          f'{1e3 * watchdog_s:.0f} ms after it; commands again {recovery_s:.2f} s after the '
          f'restart ({(cmd_t > first).sum()} after it)')
    # No command after the kill plus the TTC's stale-input limit: ttc stops at once, or on
    # an estimate older than state_timeout_s by its clock (stamps, not a loaded host's
    # delivery times; the slack is the time from ttc's check to its publish).
    assert stopped_s < rig.ttc.state_timeout_s + WATCHDOG_SLACK_S
    # By its cause, not by wall time (a loaded host stalls slave_sim too): once commands
    # stop, slave_sim applies the watchdog torque in a sample stamped after the last command
    # plus command_timeout_s and before commands come back.
    due = last + int(rig.slave_sim.command_timeout_s * 1e9)
    outage = (state.stamp_ns > due) & (state.stamp_ns < first)
    assert wd[outage].any(), f'no watchdog torque in the {outage.sum()} samples of the outage'
    # commands flow again after the restart (how soon is the host's start-up and discovery)
    assert recovery_s > 0 and (cmd_t > first).sum() > 20
