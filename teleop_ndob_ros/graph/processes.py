"""The nodes' processes: command line, environment, start (own session, parent-death
signal), poll, stop (SIGINT, SIGTERM, SIGKILL), CPU time and ``/proc`` state."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from ..nodes.security import enclave_of, security_requested
from .layout import ProcessGroup

#: SIGINT -> SIGTERM -> SIGKILL: how long each signal gets before the next (s). A node's
#: orderly stop (final diagnostics, up to 0.5 s per publisher for the recorder's acks) took
#: more than 3 s on a loaded 2-core host, and SIGTERM then cut it short: SIGINT gets 10 s.
STOP_TIMEOUTS_S = (10.0, 2.0, 2.0)

_PR_SET_PDEATHSIG = 1


def _child_setup() -> None:  # runs in the child between fork and exec
    # The kernel sends SIGTERM to the child when the runner dies, even by SIGKILL.
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def node_command(name: str, params_file: Path | str) -> list[str]:
    """The command line of one node process; with ``ROS_SECURITY_ENABLE=true``, its SROS2
    enclave (config/sros2_policy.xml)."""
    enclave = ['--enclave', enclave_of(name)] if security_requested() else []
    return [sys.executable, '-m', f'teleop_ndob_ros.nodes.{name}', '--ros-args',
            '--params-file', str(params_file), *enclave]


def child_env(domain_id: int, log_dir: Path | None = None) -> dict[str, str]:
    """The environment of a node process: private domain, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    # Tiny matrices only: BLAS worker threads add wake-ups, never speed (a 2x2 expm took
    # 8 ms instead of 8 us with the default thread count here).
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    if log_dir is not None:
        env['ROS_LOG_DIR'] = str(log_dir)
    return env


class NodeProcess:
    """One node, or a side's nodes (:mod:`.layout`), in its own process (and session);
    output to ``log_path``."""

    def __init__(self, name: str, argv: Sequence[str], env: dict[str, str], log_path: Path,
                 group: ProcessGroup | None = None) -> None:
        self.name = name
        #: the nodes it hosts: itself, or a side's nodes
        self.group = group if group is not None else ProcessGroup(name, (name,))
        self.nodes = self.group.nodes
        self.log_path = log_path
        with open(log_path, 'wb') as log:
            self.proc = subprocess.Popen(
                list(argv), env=env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=_child_setup)
        self.pid = self.proc.pid
        self.exited_at: float | None = None

    def poll(self) -> int | None:
        rc = self.proc.poll()
        if rc is not None and self.exited_at is None:
            self.exited_at = time.monotonic()
        return rc

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the node's whole process group."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, sig)

    def cpu_s(self) -> float | None:
        """User + system CPU time so far (s), None once gone."""
        return pid_cpu_s(self.pid)

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.rstrip().splitlines()[-lines:])


def exit_description(rc: int | None) -> str:
    if rc is None:
        return 'running'
    if rc < 0:
        try:
            return f'killed by {signal.Signals(-rc).name}'
        except ValueError:
            return f'killed by signal {-rc}'
    return f'exited with status {rc}'


def stop_processes(procs: Sequence[NodeProcess],
                   timeouts_s: Sequence[float] = STOP_TIMEOUTS_S) -> None:
    """SIGINT every live process, wait; then SIGTERM, wait; then SIGKILL and reap."""
    for sig, timeout in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), timeouts_s,
                            strict=True):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            return
        for p in alive:
            p.signal(sig)
            p.signal(signal.SIGCONT)  # a stopped (SIGSTOP) node handles it only when resumed
        deadline = time.monotonic() + timeout
        for p in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.proc.wait(max(0.0, deadline - time.monotonic()))
    for p in procs:  # the process groups too (a node never forks, but be sure)
        p.signal(signal.SIGKILL)


#: /proc/<pid>/stat states of a stopped process (SIGSTOP, tracing stop).
STOPPED = ('T', 't')


def proc_state(pid: int) -> str | None:
    """The state letter of a process (``R``, ``S``, ``T`` stopped, ``Z`` ...), None if gone."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def pid_cpu_s(pid: int) -> float | None:
    """User + system CPU time (s) of process ``pid`` so far, all its threads; None once
    gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system
