"""Realtime scheduling of a rig process: ``SCHED_FIFO`` for every thread, as ros2_control's
controller manager does for its loop (its ``thread_priority`` parameter), and the CPUs it
runs on (its ``cpu_affinity``).

With ``common.rt_priority`` N > 0 (``run --rt-priority N``; 0, the default, keeps the normal
scheduler) a realtime run's node processes take ``SCHED_FIFO`` N before rclpy starts a
thread (the runner passes N in :data:`RT_PRIORITY_ENV`), so every thread inherits it: the
executor's, the middleware's. The runner (its recorder and coordinator) takes N too. A
period's tick, its messages and their delivery then preempt everything at normal priority.

The runner at the nodes' priority, not below it: below them, its recorder is starved
whenever the nodes' threads hold both cores, their reliable writers resend what it has not
acknowledged, which takes more CPU at the nodes' priority, and the recorder falls further
behind until the writers' history (``pub_depth``) is overwritten. At 1 kHz in ``sides`` on
this 2-core host the runner 10 below lost 6,119-7,391 messages in each of 3 runs of 10 s
(the verdict failed and said so); at the nodes' priority, alternated with them, none
(docs/performance.md, "Realtime priority").

Without the permission (``CAP_SYS_NICE``, or an ``rtprio`` limit in
``/etc/security/limits.conf``, as ros2_control's documentation sets up) the process says so
in one warning and runs on the normal scheduler. The kernel's realtime throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a runaway FIFO thread from
taking a whole core.

With ``common.cpu_affinity: auto`` (``run --cpu-affinity auto``) the runner places each
child process on CPUs of its own (:func:`teleop_ndob_ros.graph.layout.cpu_placement`) and
passes them in :data:`CPU_AFFINITY_ENV`; the child takes them before rclpy starts a thread,
the runner takes its own, and after the graph is up the runner reads every thread's
affinity back from the kernel into the run's result and record.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

#: the environment variable the runner gives a realtime run's node processes: the priority
#: to take before rclpy starts a thread, so that every thread it starts inherits it
RT_PRIORITY_ENV = 'TELEOP_NDOB_RT_PRIORITY'


#: the environment variable the runner gives a child process with ``cpu_affinity: auto``:
#: its CPUs (``0`` or ``2,3``), taken before rclpy starts a thread, which inherit them
CPU_AFFINITY_ENV = 'TELEOP_NDOB_CPUS'


def thread_ids(pid: int | str = 'self') -> list[int]:
    """The thread ids of process ``pid`` (``[0]``, this thread, without ``/proc``)."""
    try:
        return [int(t.name) for t in Path(f'/proc/{pid}/task').iterdir()]
    except OSError:  # pragma: no cover - no /proc: this thread only
        return [0]


def set_fifo(priority: int) -> tuple[int, str | None]:
    """Every thread of this process at ``SCHED_FIFO`` ``priority``: ``(threads set, None)``,
    or ``(0, why not)`` when the scheduler refused (nothing is changed then)."""
    if not hasattr(os, 'sched_setscheduler'):  # pragma: no cover - not Linux
        return 0, 'this system has no SCHED_FIFO (os.sched_setscheduler)'
    param = os.sched_param(priority)
    done = 0
    for tid in thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            if done == 0:
                return 0, f'{exc.strerror or exc}'
            continue
        done += 1
    return done, None


def set_normal() -> None:
    """Every thread of this process back on the normal scheduler (``SCHED_OTHER``); a
    thread the system does not let go stays as it is."""
    if not hasattr(os, 'sched_setscheduler'):  # pragma: no cover - not Linux
        return
    for tid in thread_ids():
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


@contextlib.contextmanager
def batch_scheduling(policy: str) -> Iterator[str]:
    """While open, every thread of this process on ``SCHED_BATCH`` when ``policy`` is
    ``'batch'`` (``common.lockstep_sched``), and so every thread and process started
    meanwhile (they inherit it: rclpy's and the middleware's threads, the node processes);
    back on ``SCHED_OTHER`` after. Yields what it did: ``'batch'``, ``'normal'`` (asked
    for), or why nothing changed. A thread on another policy (a user's ``chrt -f``) is left
    alone.

    Why: a lockstep step is a chain of wakes, each message waking the processes that read
    it, and on the normal scheduler a woken reader preempts the publisher before it has
    reached the next reader: one ``/clock`` publish took 280-370 us of wall time for
    87-121 us of CPU in ``per-node`` (6 readers). The kernel does not preempt on behalf of a
    ``SCHED_BATCH`` task it wakes, and no privilege is needed to take it. The whole rig on
    it, on the otherwise idle 2-core development machine: the same publish 50-62 us,
    ``per-node`` and ``sides`` 1.1-1.5x faster (the runner's main thread alone on it: no
    change). But beside CPU-bound processes a woken batch task waits for theirs to end its
    slice: with two of them, ``per-node`` ran 139-142 steps/s against 366-468. So it is not
    the default (docs/performance.md, "Lockstep scheduling")."""
    if policy != 'batch':
        yield 'normal'
        return
    if not hasattr(os, 'sched_setscheduler'):  # pragma: no cover - not Linux
        yield 'this system has no SCHED_BATCH (os.sched_setscheduler)'
        return
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        yield f'left on scheduling policy {os.sched_getscheduler(0)}, not SCHED_OTHER'
        return
    already: set[int] = set()  # on SCHED_BATCH before: stays
    moved = 0
    why = 'no thread moved'
    for tid in thread_ids():
        try:
            now = os.sched_getscheduler(tid)
            if now == os.SCHED_BATCH:
                already.add(tid)
            if now != os.SCHED_OTHER:
                continue
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            why = f'SCHED_BATCH refused: {exc.strerror or exc}'
            continue
        moved += 1
    try:
        yield 'batch' if moved else why
    finally:  # every thread on it now, also those started meanwhile, but those already on it
        for tid in thread_ids():
            with contextlib.suppress(OSError):
                if tid not in already and os.sched_getscheduler(tid) == os.SCHED_BATCH:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def set_affinity(cpus: Iterable[int]) -> str | None:
    """Every thread of this process on ``cpus`` (threads started later inherit them):
    None, or why not (a thread the system refused stays as it was)."""
    if not hasattr(os, 'sched_setaffinity'):  # pragma: no cover - not Linux
        return 'this system has no CPU affinity (os.sched_setaffinity)'
    want = set(cpus)
    why = None
    for tid in thread_ids():
        try:
            os.sched_setaffinity(tid, want)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            why = f'CPUs {format_cpus(want)}: {exc.strerror or exc}'
    return why


def process_affinity(pid: int) -> frozenset[int]:
    """The CPUs any thread of process ``pid`` may run on, as the kernel has them."""
    out: set[int] = set()
    for tid in thread_ids(pid):
        with contextlib.suppress(OSError):
            out |= os.sched_getaffinity(tid or pid)
    return frozenset(out)


def format_cpus(cpus: Iterable[int]) -> str:
    """``0,2,3``: CPUs as :data:`CPU_AFFINITY_ENV` and messages write them."""
    return ','.join(str(c) for c in sorted(cpus))


def take_placed_cpus() -> None:
    """A child of a placed run: its CPUs from :data:`CPU_AFFINITY_ENV`, before rclpy starts
    a thread (nothing when unset); the runner reads back what the kernel made of it."""
    cpus = affinity_from_env()
    if cpus:
        set_affinity(cpus)


def affinity_from_env() -> frozenset[int] | None:
    """:data:`CPU_AFFINITY_ENV` as CPUs (None when unset, empty or not a list of CPUs)."""
    text = os.environ.get(CPU_AFFINITY_ENV, '')
    try:
        cpus = frozenset(int(c) for c in text.split(',')) if text else frozenset()
    except ValueError:
        return None
    return cpus if cpus and min(cpus) >= 0 else None


def priority_from_env() -> int:
    """:data:`RT_PRIORITY_ENV` as a priority (0 when unset or not 1-99)."""
    try:
        prio = int(os.environ.get(RT_PRIORITY_ENV, '0'))
    except ValueError:
        return 0
    return prio if 1 <= prio <= 99 else 0


def refusal_hint(priority: int, why: str) -> str:
    """The one warning of a process that could not take SCHED_FIFO."""
    return (f'could not enable SCHED_FIFO priority {priority} ({why}): running on the normal '
            'scheduler, so periods may be missed under load; allow realtime priority with '
            "an 'rtprio' limit in /etc/security/limits.conf or CAP_SYS_NICE, or set "
            'common.rt_priority: 0 to not ask')


def node_affinity(common: Any) -> str:
    """The run's ``common.cpu_affinity`` in realtime (``auto`` or ''), '' in lockstep."""
    return str(common.cpu_affinity) if common.timing == 'realtime' else ''


def node_priority(common: Any) -> int:
    """The nodes' SCHED_FIFO priority of a run's ``common`` parameters: ``rt_priority`` in
    realtime, 0 (the normal scheduler) in lockstep."""
    return int(common.rt_priority) if common.timing == 'realtime' else 0


def take_runner_priority(common: Any) -> str | None:
    """The runner's own SCHED_FIFO, before rclpy starts its threads (they inherit it): the
    nodes' priority, so that the recorder is never starved by them (see the module
    docstring; left on the normal scheduler it lost 255 of 5,004 messages on a topic in 5 s
    at 1 kHz in ``sides``). Returns the warning of a refusal, or None."""
    prio = node_priority(common)
    if prio <= 0:
        return None
    _done, why = set_fifo(prio)
    return None if why is None else refusal_hint(prio, why)
