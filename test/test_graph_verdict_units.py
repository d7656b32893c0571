"""The run's verdict without a running graph: findings from facts, thresholds, the log relay,
the stream watch, explicit domain leases, ``--record`` and numeric option checks."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_for

from teleop_ndob_ros.domains import DomainBusyError, acquire_id, release_id
from teleop_ndob_ros.graph.console import LOG_BURST, LogRelay, Progress
from teleop_ndob_ros.graph.options import RunError, check_record_dir
from teleop_ndob_ros.graph.processes import proc_state
from teleop_ndob_ros.graph.result import RunResult
from teleop_ndob_ros.graph.verdict import (
    DEGRADED,
    EXIT_DEGRADED,
    FAILED,
    OK,
    RunFacts,
    StreamWatch,
    ThresholdError,
    Thresholds,
    judge,
)

NS = 1_000_000_000
CMD = 'slave/effort_controller/commands'


def _facts(**kw: object) -> RunFacts:
    base: dict[str, object] = {
        'timing': 'realtime', 'planned_commands': 1000,
        'diagnostics': {'ttc': {f'published.{CMD}': '1000', 'received.slave/joint_states': '1000'},
                        'slave_sim': {'published.slave/joint_states': '1000',
                                      'watchdog_trips': '0'}},
        'recorded': {'/' + CMD: 1000, '/slave/joint_states': 1000}}
    base.update(kw)
    return RunFacts(**base)  # type: ignore[arg-type]


def test_a_clean_run_is_ok() -> None:
    v = judge(_facts())
    assert v.status == OK and v.findings == [] and v.summary() == 'ok'


def test_no_command_ever_published_fails_naming_it() -> None:
    diag = {'ttc': {f'published.{CMD}': '0'}}
    v = judge(_facts(diagnostics=diag, recorded={'/' + CMD: 0}))
    assert v.status == FAILED
    assert [f.cause for f in v.findings] == ['no_command']
    assert f'no command was ever published on {CMD}' in v.findings[0].message


@pytest.mark.parametrize(('rejected', 'status'), [(0, OK), (5, DEGRADED), (400, FAILED)])
def test_rejections_by_share_and_reason(rejected: int, status: str) -> None:
    diag = {'ttc': {f'published.{CMD}': '1000', 'received.slave/joint_states': '1000',
                    'rejected.slave/joint_states.joint_names': str(rejected),
                    'rejected.slave/joint_states.stamp_future': '0' if not rejected else '1'}}
    v = judge(_facts(diagnostics=diag))
    assert v.status == status
    if rejected:
        assert v.rejections == {'ttc': {'slave/joint_states.joint_names': rejected,
                                        'slave/joint_states.stamp_future': 1}}
        msg = v.findings[0].message
        assert (f'ttc rejected {rejected + 1} of 1000 messages on slave/joint_states' in msg
                and f'joint_names {rejected}, stamp_future 1' in msg), msg


def test_thresholds_move_the_line() -> None:
    diag = {'ttc': {f'published.{CMD}': '1000', 'received.slave/joint_states': '1000',
                    'rejected.slave/joint_states.joint_names': '400'}}
    assert judge(_facts(diagnostics=diag), Thresholds(max_reject_share=0.5)).status == DEGRADED
    assert judge(_facts(diagnostics=diag), Thresholds(max_reject_share=1.0,
                                                      degraded_reject_share=0.5)).status == OK


def test_watchdog_trip_degrades_and_strict_makes_it_exit_3() -> None:
    diag = {'ttc': {f'published.{CMD}': '1000'}, 'slave_sim': {'watchdog_trips': '2'}}
    v = judge(_facts(diagnostics=diag))
    assert v.status == DEGRADED and v.watchdog_trips == {'slave_sim': 2}
    res = RunResult(ok=True, timing='realtime', single_process=False, slave='sim',
                    master='sim', executor='events', domain_id=1, verdict=v)
    assert res.exit_code == 0 and res.as_json()['ok'] is True
    res.strict = True
    assert res.exit_code == EXIT_DEGRADED and res.as_json()['ok'] is False
    assert res.as_json()['verdict']['watchdog_trips'] == {'slave_sim': 2}


def test_recorder_loss_fails_with_the_gap() -> None:
    v = judge(_facts(recorded={'/' + CMD: 600, '/slave/joint_states': 1000}))
    assert v.status == FAILED and v.recorder_loss == {CMD: 400}
    assert f'{CMD} has 600 messages in the bag of 1000 published (400 lost' in \
        v.findings[0].message
    rec = v.as_record()
    assert rec['verdict'] == 'failed' and '400' in rec['recorder_loss']


def test_a_run_far_short_of_its_samples_fails() -> None:
    diag = {'ttc': {f'published.{CMD}': '300'}}
    v = judge(_facts(diagnostics=diag, recorded={'/' + CMD: 300}))
    assert [f.cause for f in v.findings] == ['short_run']
    assert '300 of 1000 commands (30.0 %' in v.findings[0].message


def test_a_run_error_is_the_first_finding() -> None:
    v = judge(_facts(error='node ttc (pid 1) killed by SIGKILL at sim t = 1.000 s\ntail'))
    assert v.findings[0].cause == 'run_error'
    assert v.findings[0].message == 'node ttc (pid 1) killed by SIGKILL at sim t = 1.000 s'


def test_slave_stream_that_stopped_is_named_with_its_time() -> None:
    go = 100 * NS
    w = StreamWatch()
    w.start_ns = go
    w(b'', go - NS)  # before the go signal: not watched (a late start is not a stop)
    for k in range(100):  # 1 s at 100 Hz, then silence until the end at 5 s
        w(b'', go + k * NS // 100)
    v = judge(_facts(slave_watch=w, go_ns=go, end_ns=go + 5 * NS, state_timeout_s=0.1))
    f = [x for x in v.findings if x.cause == 'slave_stopped']
    assert f and 'stopped at t = 0.990 s and did not come back (4.010 s' in f[0].message, \
        v.findings
    # it came back: a pause of 0.5 s is degraded, one of 2 s failed
    for pause_s, status in ((0.5, DEGRADED), (2.0, FAILED)):
        w2 = StreamWatch()
        w2.start_ns = go
        for t in (0.0, 0.01, 0.02, 0.02 + pause_s, 0.03 + pause_s):
            w2(b'', go + int(t * NS))
        v = judge(_facts(slave_watch=w2, go_ns=go, end_ns=go + int((0.04 + pause_s) * NS)))
        assert v.status == status, v.findings
        assert f'stopped at t = 0.020 s for {pause_s:.3f} s' in v.findings[0].message


@pytest.mark.parametrize('kw', [{'max_reject_share': -0.1}, {'min_samples_share': float('nan')},
                                {'degraded_reject_share': 0.5, 'max_reject_share': 0.2},
                                {'max_stream_gap_s': float('inf')}])
def test_thresholds_are_checked(kw: dict[str, float]) -> None:
    with pytest.raises(ThresholdError, match='--'):
        Thresholds(**kw)


def test_log_relay_prefixes_and_rate_limits() -> None:
    out = io.StringIO()
    relay = LogRelay(Progress(False), skip={'coordinator'}, stream=out)
    for i in range(LOG_BURST + 3):
        relay.relay('ttc', 30, f'dropped {i}\nsecond line')
    relay.relay('ndob', 40, 'broken')
    lines = out.getvalue().splitlines()
    assert lines[0] == 'run: [ttc] WARN: dropped 0'
    assert len([x for x in lines if '[ttc]' in x]) == LOG_BURST
    assert lines[-1] == 'run: [ndob] ERROR: broken'
    assert relay.held == 3


def test_explicit_domain_lease_refuses_another_live_holder(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    monkeypatch.setenv('TELEOP_NDOB_DOMAIN_DIR', str(tmp_path))
    other = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        (tmp_path / '7').write_text(str(other.pid))
        with pytest.raises(DomainBusyError, match=f'pid {other.pid}'):
            acquire_id(7)
    finally:
        other.kill()
        other.wait()
    assert acquire_id(7) == 0  # the holder is gone: a stale lease is taken over
    assert (tmp_path / '7').read_text() == str(os.getpid())
    release_id(7, 0)
    assert not (tmp_path / '7').exists()
    # a lease of this process (a test that leased the id) is borrowed and handed back
    (tmp_path / '8').write_text(str(os.getppid()))
    assert acquire_id(8) == os.getppid()
    assert (tmp_path / '8').read_text() == str(os.getpid())
    release_id(8, os.getppid())
    assert (tmp_path / '8').read_text() == str(os.getppid())


@pytest.mark.parametrize('where', ['/proc/teleop_bag', '/sys/teleop_bag'])
def test_record_into_a_pseudo_file_system_is_refused(where: str) -> None:
    with pytest.raises(RunError, match='pseudo file system'):
        check_record_dir(Path(where))


def test_record_on_a_read_only_mount_is_refused(tmp_path: Path) -> None:
    ro = tmp_path / 'ro'
    ro.mkdir()
    mounted = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'ro,size=64k', 'tmpfs', str(ro)],
                             capture_output=True).returncode == 0
    if not mounted:
        ro.chmod(0o555)
        if os.access(ro, os.W_OK):
            pytest.skip('neither a read-only mount nor an unwritable directory is possible')
    try:
        with pytest.raises(RunError, match=r'cannot write in .*(read-only|permission)'):
            check_record_dir(ro / 'bag')
    finally:
        if mounted:
            subprocess.run(['umount', str(ro)], check=False)


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'teleop_ndob_ros.cli', 'run', *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(('opt', 'value'), [('--graph-timeout', '-1'),
                                            ('--graph-timeout', 'nan'),
                                            ('--graph-timeout', 'inf'),
                                            ('--step-timeout', 'nan'),
                                            ('--max-reject-share', '2')])
def test_bad_numeric_run_options_exit_2_in_one_line(opt: str, value: str) -> None:
    proc = _run_cli('--duration', '1', '--t-from', '0.5', '--slave', 'external', opt, value)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count('\n') == 0 and opt in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr


def test_record_under_proc_exits_2_without_a_recorded_line() -> None:
    proc = _run_cli('--duration', '1', '--t-from', '0.5', '--record', '/proc/teleop_bag')
    assert proc.returncode == 2, proc.stderr
    assert 'pseudo file system' in proc.stderr and 'run: recorded' not in proc.stderr


def test_proc_state_sees_a_stopped_process() -> None:
    p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        os.kill(p.pid, signal.SIGSTOP)
        wait_for(lambda: proc_state(p.pid) == 'T', 10.0, what='the stopped state')
        os.kill(p.pid, signal.SIGCONT)
        wait_for(lambda: proc_state(p.pid) != 'T', 10.0, what='the resumed state')
    finally:
        p.kill()
        p.wait()
    assert proc_state(p.pid) is None


def _maps(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return ''


@pytest.mark.parametrize('stage', ['yaml', 'numpy', 'rclpy'])
def test_sigint_while_importing_gives_no_traceback(stage: str) -> None:
    """Ctrl-C once the package is importing (a library of that stage is mapped): exit 130,
    no traceback, whichever import it lands in."""
    exe = Path(sys.executable).with_name('teleop-ndob')
    cmd = [str(exe)] if exe.exists() else [sys.executable, '-m', 'teleop_ndob_ros.cli']
    p = subprocess.Popen([*cmd, 'run', '--duration', '30'], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: stage in _maps(p.pid) or p.poll() is not None, 60.0,
                 what=f'{stage} to be loaded', poll_s=0.002)
        p.send_signal(signal.SIGINT)
        _out, err = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 130, err
    assert 'Traceback' not in err, err


def test_a_released_domain_rests_before_it_is_leased_again(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """A killed run's DDS participants linger on its domain until their lease expires: the
    next automatic lease takes another id, so the next run does not see them as a rig."""
    from teleop_ndob_ros.domains import acquire, release

    monkeypatch.setenv('TELEOP_NDOB_DOMAIN_DIR', str(tmp_path))
    first = acquire(first=1, last=3)
    release(first)
    second = acquire(first=1, last=3)
    assert second != first
    release(second)
    third = acquire(first=1, last=3)
    assert third not in (first, second)
    release(third)
    assert acquire(first=1, last=3) in (1, 2, 3)  # all resting: one is handed out anyway


def test_diagnostics_of_a_restarted_node_add_up() -> None:
    """``--allow-restart``: the new process counts from 0; the run's counts go on."""
    pytest.importorskip('rclpy')
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from teleop_ndob_ros.graph.readiness import DiagnosticsTap

    def status(**vals: str) -> bytes:
        st = DiagnosticStatus(name='ttc', values=[KeyValue(key=k.replace('_', '.', 1), value=v)
                                                  for k, v in vals.items()])
        return serialize_message(DiagnosticArray(status=[st]))

    tap = DiagnosticsTap()
    tap(status(published_cmd='2000', matched_cmd='1', period_p99_us='12.5'), 0)
    tap(status(published_cmd='10', matched_cmd='0', period_p99_us='9.0'), 0)  # restarted
    tap(status(published_cmd='30', matched_cmd='1', period_p99_us='9.5'), 0)
    assert tap.latest['ttc'] == {'published.cmd': '2030', 'matched.cmd': '1',
                                 'period.p99_us': '9.5'}


def test_a_restarted_nodes_topics_are_not_judged_for_recorder_loss() -> None:
    # A restarted node counts from zero and publishes before the recorder matched it: its
    # topics' loss is not judged (degraded, named), while another node's loss still fails.
    from teleop_ndob_ros.graph.verdict import RunFacts, judge

    diags = {'ndob': {'published.ndob/disturbance_estimate': '926'},
             'ttc': {'published.slave/effort_controller/commands': '1000'}}
    recorded = {'/ndob/disturbance_estimate': 895, '/slave/effort_controller/commands': 1000}
    plain = judge(RunFacts(timing='lockstep', planned_commands=1000, diagnostics=diags,
                           recorded=recorded))
    assert plain.status == 'failed'
    assert [f.cause for f in plain.findings if f.severity == 'failed'] == ['recorder_loss']
    restarted = judge(RunFacts(timing='lockstep', planned_commands=1000, diagnostics=diags,
                               recorded=recorded, restarted=frozenset({'ndob'})))
    assert restarted.status == 'degraded', restarted.findings
    assert any(f.cause == 'restarted' and f.node == 'ndob' for f in restarted.findings)
    short = dict(recorded, **{'/slave/effort_controller/commands': 900})
    other = judge(RunFacts(timing='lockstep', planned_commands=1000, diagnostics=diags,
                           recorded=short, restarted=frozenset({'ndob'})))
    assert other.status == 'failed'


def test_a_restarted_node_is_back_once_every_topic_it_publishes_is_recorded_anew() -> None:
    # Back means: on every topic the node publishes, a recorded message published after its
    # exit was noticed (one in flight from the dead process was published before it).
    from teleop_ndob_ros.graph.readiness import RejoinWatch
    from teleop_ndob_ros.graph.verdict import RunFacts, judge
    from teleop_ndob_ros.nodes.recorder import TopicCounters

    reqs = [('master_sim', 'pub', '/master/joint_states'),
            ('master_sim', 'pub', '/master/joint_accelerations'),
            ('master_sim', 'sub', '/human/force'), ('ttc', 'pub', '/slave/cmd')]
    watch = RejoinWatch(reqs)

    def counters(**last: int) -> dict[str, TopicCounters]:
        names = {'state': '/master/joint_states', 'accel': '/master/joint_accelerations',
                 'cmd': '/slave/cmd'}
        return {names[k]: TopicCounters(5, 5, 5, v) for k, v in last.items()}

    watch.exited('master_sim', 1_000)
    assert watch.waiting == ['master_sim']
    # in flight from the dead process, or only one of its two topics: not back
    assert watch.back(counters(state=900, accel=990), 1_100) == []
    assert watch.back(counters(state=1_500, accel=990, cmd=2_000), 1_600) == []
    assert watch.back(counters(state=1_500), 1_600) == []
    back = watch.back(counters(state=1_500, accel=1_200), 3_000)
    assert back == [('master_sim', ['/master/joint_states', '/master/joint_accelerations'],
                     2e-6)]
    assert watch.waiting == [] and watch.back(counters(state=9_000, accel=9_000), 9_000) == []
    # the verdict names whether it came back
    for rejoined, says in (({'ndob': 2.5}, 'recorded again 2.5 s after it exited'),
                           ({}, 'not recorded again before the end')):
        v = judge(RunFacts(timing='realtime', planned_commands=0, diagnostics={}, recorded={},
                           restarted=frozenset({'ndob'}), rejoined=rejoined))
        assert any(f.cause == 'restarted' and says in f.message for f in v.findings)
