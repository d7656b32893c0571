"""nodes/rt.py: SCHED_FIFO for every thread of a process, or one clear refusal that changes
nothing; the runner's environment hand-over."""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path

import pytest

from teleop_ndob_ros.nodes import rt


def _policies() -> dict[int, int]:
    out = {}
    for t in Path('/proc/self/task').iterdir():
        try:
            out[int(t.name)] = os.sched_getscheduler(int(t.name))
        except ProcessLookupError:
            continue
    return out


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
