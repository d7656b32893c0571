"""nodes/rt.py: SCHED_FIFO for every thread of a process, or one clear refusal that changes
nothing; the CPUs of every thread, as the kernel reports them back; the runner's
environment hand-over of both."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from teleop_ndob_ros.nodes import rt

T = TypeVar('T')


def _per_thread(read: Callable[[int], T]) -> dict[int, T]:
    """``read(tid)`` of every thread of this process, straight from ``/proc``."""
    out = {}
    for t in Path('/proc/self/task').iterdir():
        try:
            out[int(t.name)] = read(int(t.name))
        except ProcessLookupError:
            continue
    return out


def _policies() -> dict[int, int]:
    return _per_thread(os.sched_getscheduler)


@pytest.mark.skipif(not hasattr(os, 'sched_setscheduler'), reason='Linux only')
def test_every_thread_takes_fifo_or_nothing_changes() -> None:
    stop = threading.Event()
    worker = threading.Thread(target=stop.wait, daemon=True)  # a second thread to cover
    worker.start()
    before = _policies()
    try:
        done, why = rt.set_fifo(1)
        after = _policies()
        if why is None:  # permitted (root, CAP_SYS_NICE or an rtprio limit)
            assert done == len(after) >= 2
            assert set(after.values()) == {os.SCHED_FIFO}
        else:  # refused: the reason, and every thread as it was
            assert done == 0 and why
            assert after == before
        rt.set_normal()
        assert set(_policies().values()) == {os.SCHED_OTHER}  # back, every thread
    finally:
        for tid in _policies():
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        stop.set()
        worker.join()


def test_a_refusal_says_why_and_how_to_allow_it(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []

    def refuse(tid: int, policy: int, param: object) -> None:
        calls.append(tid)
        raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    done, why = rt.set_fifo(50)
    assert (done, why) == (0, 'Operation not permitted')
    assert len(calls) == 1  # the first refusal ends it: nothing half-set
    hint = rt.refusal_hint(50, why)
    for part in ('SCHED_FIFO priority 50', 'Operation not permitted', 'rtprio',
                 'CAP_SYS_NICE', 'common.rt_priority: 0'):
        assert part in hint


@pytest.mark.parametrize('value, expected', [('50', 50), ('1', 1), ('99', 99), ('0', 0),
                                             ('100', 0), ('-3', 0), ('x', 0), (None, 0)])
def test_the_priority_from_the_runner(monkeypatch: pytest.MonkeyPatch, value: str | None,
                                      expected: int) -> None:
    if value is None:
        monkeypatch.delenv(rt.RT_PRIORITY_ENV, raising=False)
    else:
        monkeypatch.setenv(rt.RT_PRIORITY_ENV, value)
    assert rt.priority_from_env() == expected


@pytest.mark.parametrize('timing, prio, expected', [('realtime', 50, [50]), ('realtime', 0, []),
                                                    ('lockstep', 50, [])])
def test_the_runner_takes_the_nodes_priority(monkeypatch: pytest.MonkeyPatch, timing: str,
                                             prio: int, expected: list[int]) -> None:
    # Below the nodes the recorder is starved whenever they hold the cores, and their
    # reliable writers' resends starve it further until their history is overwritten: the
    # runner (recorder, coordinator) runs at the nodes' own priority, or not at FIFO at all.
    from types import SimpleNamespace

    asked: list[int] = []
    monkeypatch.setattr(rt, 'set_fifo', lambda p: (asked.append(p), (1, None))[1])
    common = SimpleNamespace(timing=timing, rt_priority=prio)
    assert rt.take_runner_priority(common) is None
    assert asked == expected
    assert rt.node_priority(common) == (expected[0] if expected else 0)


def _thread_cpus() -> dict[int, set[int]]:
    return _per_thread(os.sched_getaffinity)


@pytest.mark.skipif(not hasattr(os, 'sched_setaffinity'), reason='Linux only')
def test_every_thread_takes_the_cpus_and_the_kernel_reports_them() -> None:
    before = os.sched_getaffinity(0)
    one = {min(before)}
    stop = threading.Event()
    worker = threading.Thread(target=stop.wait, daemon=True)  # a thread started before
    worker.start()
    try:
        assert rt.set_affinity(one) is None
        cpus = _thread_cpus()
        assert len(cpus) >= 2 and all(c == one for c in cpus.values()), cpus
        assert rt.process_affinity(os.getpid()) == one
        later: list[set[int]] = []  # a thread started after inherits them
        t = threading.Thread(target=lambda: later.append(os.sched_getaffinity(0)))
        t.start()
        t.join()
        assert later == [one]
    finally:
        assert rt.set_affinity(before) is None
        stop.set()
        worker.join()
    assert all(c == before for c in _thread_cpus().values())  # back, every thread
    assert rt.process_affinity(os.getpid()) == before


def test_a_refused_cpu_set_says_which_and_why(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(tid: int, cpus: object) -> None:
        raise OSError(22, 'Invalid argument')

    monkeypatch.setattr(os, 'sched_setaffinity', refuse)
    assert rt.set_affinity({7, 3}) == 'CPUs 3,7: Invalid argument'


@pytest.mark.parametrize('value, expected', [('0', {0}), ('2,3', {2, 3}), ('3,2', {2, 3}),
                                             ('', None), ('x', None), ('1,-1', None),
                                             (None, None)])
def test_the_cpus_from_the_runner(monkeypatch: pytest.MonkeyPatch, value: str | None,
                                  expected: set[int] | None) -> None:
    if value is None:
        monkeypatch.delenv(rt.CPU_AFFINITY_ENV, raising=False)
    else:
        monkeypatch.setenv(rt.CPU_AFFINITY_ENV, value)
    assert rt.affinity_from_env() == expected
    if expected:
        assert rt.format_cpus(expected) == ','.join(str(c) for c in sorted(expected))


def test_cpu_affinity_is_realtime_only() -> None:
    from types import SimpleNamespace

    assert rt.node_affinity(SimpleNamespace(timing='realtime', cpu_affinity='auto')) == 'auto'
    assert rt.node_affinity(SimpleNamespace(timing='realtime', cpu_affinity='')) == ''
    assert rt.node_affinity(SimpleNamespace(timing='lockstep', cpu_affinity='auto')) == ''


@pytest.mark.skipif(not hasattr(os, 'SCHED_BATCH'), reason='Linux only')
def test_lockstep_batch_reaches_every_thread_and_child_and_is_given_back() -> None:
    import subprocess
    import sys

    stop = threading.Event()
    before = threading.Thread(target=stop.wait, daemon=True)  # started before: moved too
    before.start()
    assert set(_policies().values()) == {os.SCHED_OTHER}
    try:
        with rt.batch_scheduling('batch') as did:
            assert did == 'batch'
            inside = threading.Thread(target=stop.wait, daemon=True)  # inherits it
            inside.start()
            assert set(_policies().values()) == {os.SCHED_BATCH}
            # a process started meanwhile, as the runner starts the nodes: the kernel's
            # view of the child's own thread
            code = 'import os; print(os.sched_getscheduler(0))'
            child = subprocess.run([sys.executable, '-c', code], capture_output=True,
                                   text=True, check=True)
            assert int(child.stdout) == os.SCHED_BATCH
        assert set(_policies().values()) == {os.SCHED_OTHER}
        with rt.batch_scheduling('normal') as did:  # asked for the normal scheduler
            assert did == 'normal' and set(_policies().values()) == {os.SCHED_OTHER}
    finally:
        stop.set()


@pytest.mark.skipif(not hasattr(os, 'SCHED_BATCH'), reason='Linux only')
def test_lockstep_batch_leaves_a_users_realtime_thread_alone() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        pytest.skip('SCHED_FIFO not permitted here')
    try:
        with rt.batch_scheduling('batch') as did:
            assert 'not SCHED_OTHER' in did
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
