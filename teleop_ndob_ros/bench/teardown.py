"""BENCHMARK BASELINES ONLY: what the bench's bare graphs share (:mod:`.baselines`,
:mod:`.bare_realtime`): a child process hosting relay nodes until stopped, and the
teardown of the measuring side."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from collections.abc import Callable, Sequence
from typing import Any


def stop_graph(ex: Any, ctx: Any, nodes: Sequence[Any], children: Sequence[Any],
               sig: int) -> None:
    """End a measurement's graph: its local ``nodes``, executor and context, then each
    child process by ``sig`` (killed after 10 s)."""
    import rclpy

    for node in nodes:
        ex.remove_node(node)
        node.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown(context=ctx)
    for c in children:
        c.send_signal(sig)
    for c in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.wait(10)
        if c.poll() is None:
            c.kill()


def host_until_stopped(make_nodes: Callable[[Any], Sequence[Any]], domain_id: int,
                       prepare: Callable[[], None] | None = None) -> int:
    """Child: the nodes ``make_nodes(context)`` in one process, one EventsExecutor, until
    SIGINT or SIGTERM; ``prepare`` runs once they are added."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    ex = EventsExecutor(context=ctx)
    nodes = make_nodes(ctx)
    for n in nodes:
        ex.add_node(n)
    if prepare is not None:
        prepare()
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    try:
        with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
            while ctx.ok() and not stop:
                ex.spin_once(timeout_sec=0.1)
    finally:
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return 0
