"""The base class of the rig's nodes, and their ``main``.

:class:`RigNode` declares :class:`~teleop_ndob_ros.params.CommonParams` and the node's own
dataclass, subscribes ``/clock`` (lockstep) or ``rig/start_time`` (realtime), runs the
realtime timer and publishes diagnostics. It is built in layers, one concern each, every
layer a subclass of the one below:

* :mod:`.parameters`: declaring a parameter dataclass, live updates (validate, then apply);
* :mod:`.safety`: guarded callbacks, rejected inputs, stamp checks, the fatal stop;
* :mod:`.timing`: the sample grid (:class:`~teleop_ndob_ros.core.grid.SampleGrid`), the
  ``/clock`` steps and the realtime timer, timing statistics;
* :mod:`.diagnostics`: traffic counters and the ``DiagnosticStatus``.

:func:`run_node` is the Jazzy ``main`` idiom for one node.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any, ClassVar

import rclpy
from rclpy.executors import ExternalShutdownException

from ..core.errors import CoreError
from ..core.validation import FloatArray
from ..params import CommonParams, ParamError, robot_sizes
from .auth import NodeAuth, Verifier
from .convert import JointStateReader, StampCheck, parse_joint_state
from .diagnostics import DiagnosedNode
from .parameters import declare_params
from .stop_signals import handler_options, stop_signals


class RigNode(DiagnosedNode):
    """Base class of the five rig nodes (see the module docstring).

    In-process users (the runner) watch :attr:`fatal_error` (None while healthy) or
    :attr:`fatal_future` (done with the message when the node stopped on a fatal error), or
    call :meth:`raise_if_fatal`.
    """

    node_name: ClassVar[str] = ''
    params_type: ClassVar[type] = object
    #: the run key's tags on the node's inputs and outputs (set by each node)
    auth: NodeAuth

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(self.node_name, **kwargs)
        self.init_safety()
        # Per-joint arrays take the robot's length: checked by scenario.node_model.
        self.common: CommonParams = declare_params(self, CommonParams, section='common')
        self.params: Any = declare_params(
            self, self.params_type, section=self.node_name,
            sizes=robot_sizes(self.node_name, len(self.common.joints), None))
        self.init_clock(self.common)
        self.init_diagnostics()
        self.subscribe_trigger()
        self.watch_live_params(self.params_type)

    def take_joint_state(self, data: bytes, reader: JointStateReader, stamps: StampCheck,
                         verifier: Verifier, senders: Sequence[str]
                         ) -> tuple[int, FloatArray | None, FloatArray | None, FloatArray | None]:
        """One JointState input, checked: its tag (``verifier``; a rejection names the
        topic's publishers outside ``senders``), its joints (``reader``) and its stamp
        (``stamps``, against the node's time), then accepted.

        :return: ``(stamp_ns, position, velocity, effort)`` in joint order.
        :raises BadInputError: for a message that fails a check (nothing is accepted).
        """
        msg = parse_joint_state(data)
        self.auth.check_joint_state(verifier, msg, senders, data)
        q, qd, effort = reader.read(msg)
        stamp = msg.stamp_ns
        self.check_stamp(stamps, stamp)
        stamps.accept(stamp)
        verifier.accept(stamp)
        return stamp, q, qd, effort

    def destroy_node(self) -> None:
        """Publish the final diagnostics, then destroy the node."""
        self.publish_final_diagnostics()
        super().destroy_node()  # type: ignore[no-untyped-call]


def run_node(node_class: type[RigNode], args: list[str] | None = None) -> int:
    """The Jazzy ``main`` idiom for one node (:func:`run_nodes` of one)."""
    return run_nodes([node_class], args, name=node_class.node_name)


def realtime_priority(nodes: Sequence[Any]) -> None:
    """A realtime run's process (its nodes' ``common.timing``): every thread at
    ``SCHED_FIFO`` ``common.rt_priority`` (nodes/rt.py), said in the first node's log: one
    info line, or one warning when the system refused."""
    from .rt import node_priority, refusal_hint, set_fifo

    prio = node_priority(nodes[0].common) if nodes else 0
    if prio <= 0:
        return
    done, why = set_fifo(prio)
    log = nodes[0].get_logger()
    if why is None:
        log.info(f'SCHED_FIFO priority {prio} on {done} threads')
    else:
        log.warning(refusal_hint(prio, why))


def run_nodes(node_classes: Sequence[type[RigNode]], args: list[str] | None = None, *,
              name: str) -> int:
    """The Jazzy ``main`` idiom for the nodes of one process, in one EventsExecutor;
    returns the process exit status: 0 after a normal stop (SIGINT, SIGTERM, external
    shutdown), 1 after a fatal error (divergence) of any of them (the others stop with it),
    2 for bad parameters.

    SIGINT and SIGTERM are handled here rather than by rclpy, so that every node still
    publishes its final diagnostics on a live context before it is destroyed.

    :param name: the process's name in its messages (the node's, or ``host``).
    """
    from .rt import priority_from_env, set_fifo, take_placed_cpus
    from .security import security_refusal

    refusal = security_refusal()  # SROS2 asked of an install without it (docs/security.md)
    if refusal is not None:
        print(f'{name}: {refusal}', file=sys.stderr)
        return 2
    early = priority_from_env()
    if early:  # a realtime run's process: before rclpy starts a thread (nodes/rt.py)
        set_fifo(early)
    take_placed_cpus()  # cpu_affinity auto, likewise before rclpy starts a thread
    with stop_signals() as stop:
        return _run_nodes(node_classes, args, name, stop)


def _run_nodes(node_classes: Sequence[type[RigNode]], args: list[str] | None, name: str,
               stop: list[int] | None) -> int:
    """:func:`run_nodes` once the signals are ours (``stop``; ``None``: rclpy's)."""
    from rclpy.experimental import EventsExecutor  # type: ignore[attr-defined]
    from rclpy.task import Future

    rclpy.init(args=args, signal_handler_options=handler_options(stop))
    nodes: list[RigNode] = []
    status = 0
    executor: Any = None
    try:
        executor = EventsExecutor()
        for node_class in node_classes:
            node = node_class()
            nodes.append(node)
            executor.add_node(node)
        realtime_priority(nodes)
        # Any node's fatal error stops the process: the runner sees the exit, and the
        # node's log line names it.
        any_fatal: Future = Future()  # type: ignore[no-untyped-call]
        for node in nodes:
            node.fatal_future.add_done_callback(
                lambda f, fut=any_fatal: fut.done() or fut.set_result(f.result()))
        # A bounded wait in a loop: on rclpy 7.1.6 the EventsExecutor's
        # spin_until_future_complete without a timeout never runs a callback; the bound
        # is also how soon a signal is noticed.
        while not stop and rclpy.ok() and not any_fatal.done():  # type: ignore[attr-defined]
            executor.spin_until_future_complete(any_fatal, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParamError, CoreError) as exc:
        print(f'{name}: bad parameters: {exc}', file=sys.stderr)
        status = 2
    finally:
        for node in nodes:
            if node.fatal_error is not None:
                if len(node_classes) > 1:
                    print(f'{name}: node {node.get_name()} stopped on a fatal error: '
                          f'{node.fatal_error}', file=sys.stderr, flush=True)
                status = 1
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown()  # type: ignore[attr-defined]
    return status
