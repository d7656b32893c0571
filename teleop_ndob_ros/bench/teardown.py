"""BENCHMARK BASELINES ONLY: the teardown the bench's bare graphs share
(:mod:`.baselines`, :mod:`.bare_realtime`)."""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Sequence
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
