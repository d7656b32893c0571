"""Process layouts: which process hosts which node of the rig.

The nodes are the same separate rclpy nodes on the same topics in every layout; a layout only
groups them into processes:

* ``per-node``: one process per node (the most isolation: a node that dies takes nothing
  else with it);
* ``sides``: two processes, as a real rig is deployed: the robot side (``human_force``,
  ``master_sim``, ``slave_sim``, which stands in for the hardware) and the controller side
  (``link`` when a link runs, ``ndob``, ``ttc``);
* ``single``: every node in the runner's own executor (``--single-process``).

With ``--hosts netns`` (:mod:`.netns`) the sides of ``sides`` are the network's instead: the
master side (``human_force``, ``master_sim``) and the slave side (``slave_sim``, ``link``,
``ndob``, ``ttc``), one process in each namespace.

The coordinator and the recorder always live in the runner: the recorder's taps
(diagnostics, log relay, the slave stream watch) feed the runner's checks directly, and in
``single`` it then costs no process switch at all (the layout with a third of per-node's
CPU per step, docs/performance.md). A recorder in a process of its own was not measured.

A process hosting several nodes runs :mod:`teleop_ndob_ros.nodes.host`: one context, one
EventsExecutor, each node still its own ``rclpy.node.Node``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

LAYOUTS = ('per-node', 'sides', 'single')
#: the robot side of ``sides`` (the rest is the controller side)
ROBOT_SIDE = ('human_force', 'master_sim', 'slave_sim')
CONTROLLER_SIDE = ('link', 'ndob', 'ttc')
#: realtime's default layout: the only one whose nodes use both cores of a 2-core machine
#: (the robot side and the controller side each on one, the runner's recorder between
#: them); ``single`` is CPU-bound on one core from ~600 Hz. At 1 kHz on the development
#: machine it achieved the most periods of the three (docs/performance.md, "Process
#: layouts"). With SROS2 (an enclave per process) the default is ``per-node``.
REALTIME_DEFAULT = 'sides'
#: lockstep's default layout: every node in its own process, the isolation of a real
#: deployment (``single`` steps fastest; the demo uses it)
LOCKSTEP_DEFAULT = 'per-node'


class LayoutError(ValueError):
    """A layout name or combination that cannot run; the message names it."""


@dataclass(frozen=True)
class ProcessGroup:
    """The nodes one child process hosts.

    :param name: the process's name in messages and ``cpu_pct_per_node``: the node's own
        name for one node, ``robot_side`` / ``controller_side`` for a side.
    :param nodes: the rig nodes it hosts, in start order.
    """

    name: str
    nodes: tuple[str, ...]

    def describe(self) -> str:
        """``node ttc`` or ``controller_side (nodes ndob, ttc)``, for messages."""
        if len(self.nodes) == 1 and self.nodes[0] == self.name:
            return f'node {self.name}'
        return f'{self.name} (nodes {", ".join(self.nodes)})'


def check_layout(layout: str) -> str:
    """:return: ``layout``. :raises LayoutError: for a name not in :data:`LAYOUTS`."""
    if layout not in LAYOUTS:
        raise LayoutError(f'--layout {layout!r}: expected one of {list(LAYOUTS)}')
    return layout


def resolve_layout(layout: str | None, *, single_process: bool, timing: str,
                   security: bool = False) -> str:
    """The run's layout: ``layout`` if given, ``single`` for the old ``single_process``
    flag, else the default for ``timing`` (``per-node`` for realtime with ``security``:
    ``sides`` needs an SROS2 enclave per node in one process).

    :raises LayoutError: a bad name, or ``single_process`` with another layout.
    """
    if layout is not None:
        check_layout(layout)
        if single_process and layout != 'single':
            raise LayoutError(f'--single-process is --layout single; it contradicts '
                              f'--layout {layout}')
        return layout
    if single_process:
        return 'single'
    if timing != 'realtime':
        return LOCKSTEP_DEFAULT
    return 'per-node' if security and REALTIME_DEFAULT == 'sides' else REALTIME_DEFAULT


def process_groups(layout: str, nodes: Sequence[str], *, network_sides: bool = False
                   ) -> list[ProcessGroup]:
    """The child processes of ``layout`` for the run's rig ``nodes`` (those that run: an
    external slave or a replayed master leaves some out); a side with no node left is no
    process. ``single`` has none: every node is in the runner.

    :param network_sides: ``--hosts netns``: ``sides`` are the master side and the slave
        side of the network (:data:`.netns.MASTER_SIDE`, :data:`.netns.SLAVE_SIDE`).
    """
    check_layout(layout)
    if layout == 'single':
        return []
    if layout == 'per-node':
        return [ProcessGroup(n, (n,)) for n in nodes]
    out = []
    from .netns import MASTER_SIDE, SLAVE_SIDE

    sides = ((('master_side', MASTER_SIDE), ('slave_side', SLAVE_SIDE)) if network_sides else
             (('robot_side', ROBOT_SIDE), ('controller_side', CONTROLLER_SIDE)))
    for name, side in sides:
        members = tuple(n for n in nodes if n in side)
        if members:
            out.append(ProcessGroup(name, members))
    rest = [n for n in nodes if not any(n in side for _, side in sides)]
    if rest:
        raise LayoutError(f'--layout sides: no side for node(s) {rest}')
    return out


def cpu_placement(groups: Sequence[ProcessGroup], allowed: Iterable[int]
                  ) -> tuple[dict[str, frozenset[int]], frozenset[int]] | None:
    """``common.cpu_affinity: auto``: the CPUs of each child process and of the runner,
    within ``allowed`` (the runner's own affinity, so ``taskset -c`` chooses them).

    The robot side's processes (every node of the process in :data:`ROBOT_SIDE`: the robot
    side of ``sides``, its nodes in ``per-node``, the network's master side) share the
    lowest allowed CPU, the others (the controller side) the next; the runner takes the rest,
    or with two CPUs the controller side's. Measured on the 2-core development machine at
    1 kHz in ``sides``, that placement cut the rig's CPU by a fifth and its missed periods
    by half, and the runner beside the robot side instead was worse (docs/performance.md,
    "CPU affinity"). Each wake of a process on the other core costs an interrupt between
    the cores, which on a VM is a trip through the hypervisor.

    :return: ``({process name: CPUs}, runner's CPUs)``, or None when there is nothing to
        place: fewer than two CPUs allowed, or no child process (``single``).
    """
    cpus = sorted(set(allowed))
    if len(cpus) < 2 or not groups:
        return None
    robot, controller = frozenset(cpus[:1]), frozenset(cpus[1:2])
    placed = {g.name: robot if all(n in ROBOT_SIDE for n in g.nodes) else controller
              for g in groups}
    return placed, frozenset(cpus[2:]) or controller


def group_command(group: ProcessGroup, params_file: Path | str, *, security: bool
                  ) -> list[str]:
    """The command line of one child process: a node's own module for a one-node group
    (``python -m teleop_ndob_ros.nodes.<name>``, what a user restarts by hand), else the
    host (:mod:`teleop_ndob_ros.nodes.host`).

    :param security: ``ROS_SECURITY_ENABLE=true``: a one-node process gets its enclave.
    :raises LayoutError: security with a several-node process: an SROS2 enclave is per
        process, and config/sros2_policy.xml grants each node only its own topics.
    """
    from ..nodes.security import enclave_of

    if len(group.nodes) == 1 and group.nodes[0] == group.name:
        enclave = ['--enclave', enclave_of(group.name)] if security else []
        return [sys.executable, '-m', f'teleop_ndob_ros.nodes.{group.name}', '--ros-args',
                '--params-file', str(params_file), *enclave]
    if security:
        raise LayoutError(f'{group.describe()}: with ROS_SECURITY_ENABLE=true every node '
                          'needs its own SROS2 enclave, so its own process: use '
                          '--layout per-node')
    return [sys.executable, '-m', 'teleop_ndob_ros.nodes.host', '--nodes',
            ','.join(group.nodes), '--ros-args', '--params-file', str(params_file)]


def restart_hint(group: ProcessGroup, params_file: str | None) -> str:
    """How to restart one process by hand (``--allow-restart``)."""
    if len(group.nodes) == 1:
        return f'python -m teleop_ndob_ros.nodes.{group.nodes[0]} --ros-args --params-file ' \
               f'{params_file}'
    return (f'python -m teleop_ndob_ros.nodes.host --nodes {",".join(group.nodes)} '
            f'--ros-args --params-file {params_file}')
