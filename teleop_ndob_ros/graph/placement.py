"""``common.cpu_affinity: auto`` from the runner's side: which CPUs each process of a
realtime run takes, the runner's own, and what the kernel has once the graph is up.

Where each process goes is :func:`.layout.cpu_placement`; the syscalls are
:mod:`teleop_ndob_ros.nodes.rt`'s. A child takes its CPUs from the environment before rclpy
starts a thread; the runner takes its own before its context starts, and gives them back
when the run ends, so a program that called ``run_graph`` goes on as it was.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

from ..nodes import rt
from .layout import ProcessGroup, cpu_placement

RUNNER = 'runner'


class RunPlacement:
    """The CPUs of one run's processes (:attr:`children`, :attr:`runner`), or none.

    :param common: the run's ``common`` parameters (``cpu_affinity``, ``timing``).
    :param groups: the run's child processes (:func:`.layout.process_groups`).
    """

    def __init__(self, common: Any, groups: Sequence[ProcessGroup]) -> None:
        self.children: dict[str, frozenset[int]] = {}
        self.runner: frozenset[int] | None = None
        #: why ``auto`` placed nothing, for the progress line; None when placed or not asked
        self.not_placed: str | None = None
        self._before: frozenset[int] | None = None
        if rt.node_affinity(common) != 'auto':
            return
        allowed = frozenset(os.sched_getaffinity(0))
        placed = cpu_placement(groups, allowed)
        if placed is None:  # layout single (no child) places nothing and says nothing
            if groups:
                self.not_placed = (f'cpu_affinity auto: nothing placed: this run may use '
                                   f'CPU {rt.format_cpus(allowed)} only, two are needed')
            return
        self.children, self.runner = placed

    def take(self) -> str | None:
        """The runner's own CPUs, before its context starts; the warning of a refusal."""
        if self.runner is None:
            return None
        self._before = frozenset(os.sched_getaffinity(0))
        return rt.set_affinity(self.runner)

    def restore(self) -> None:
        """The runner back on the CPUs it had before :meth:`take`."""
        if self._before is not None:
            rt.set_affinity(self._before)
            self._before = None

    def env(self, name: str, env: dict[str, str]) -> dict[str, str]:
        """The environment of child process ``name``: ``env``, with its CPUs if placed."""
        cpus = self.children.get(name)
        if cpus is None:
            return env
        return {**env, rt.CPU_AFFINITY_ENV: rt.format_cpus(cpus)}

    def describe(self) -> str | None:
        """The progress line's: ``robot_side on CPU 0, controller_side on CPU 1, runner on
        CPU 1``, why nothing was placed, or None when nothing was asked."""
        if self.runner is None:
            return self.not_placed
        parts = [*self.children.items(), (RUNNER, self.runner)]
        return ', '.join(f'{name} on CPU {rt.format_cpus(c)}' for name, c in parts)

    @staticmethod
    def record_text(actual: dict[str, list[int]]) -> str:
        """The run record's ``cpu_affinity``: ``robot_side: 0; controller_side: 1; ...``."""
        return '; '.join(f'{name}: {rt.format_cpus(cpus)}' for name, cpus in actual.items())

    def read_back(self, pids: Iterable[tuple[str, int]]) -> tuple[dict[str, list[int]], list[str]]:
        """What the kernel has for every thread of each process ``(name, pid)`` and of the
        runner: ``({name: CPUs}, [one line per process not where it was placed])``."""
        actual = {name: sorted(rt.process_affinity(pid)) for name, pid in pids}
        actual[RUNNER] = sorted(rt.process_affinity(os.getpid()))
        want = {**self.children, **({RUNNER: self.runner} if self.runner else {})}
        wrong = [f'{name}: placed on CPU {rt.format_cpus(cpus)}, but its threads may run on '
                 f'{rt.format_cpus(actual[name]) or "none"}'
                 for name, cpus in want.items() if name in actual and set(actual[name]) != cpus]
        return actual, wrong
