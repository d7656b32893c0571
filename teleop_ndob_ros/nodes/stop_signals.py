"""SIGINT and SIGTERM as a request to stop, not an exception: the handlers of the node
processes (:func:`.base.run_nodes`) and of the recorder's console script.

rclpy's own handlers shut the context down from the signal. A loop caught between its
``rclpy.ok()`` and its wait then raised "context is not valid" (the recorder's console
script exited 1 on Ctrl-C, 1 suite run in 6), and a node could not publish its final
diagnostics on a live context. Here the signal only appends to a list the loop checks.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def stop_signals() -> Iterator[list[int] | None]:
    """Within: SIGINT and SIGTERM append their number to the yielded list; after: the
    previous handlers. Yields ``None`` outside the main thread, where signals stay rclpy's
    (pass :func:`handler_options` of the result to ``rclpy.init``)."""
    stop: list[int] = []
    previous: dict[signal.Signals, Any] = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, _frame: stop.append(signum))
    except ValueError:  # not the main thread: leave signals to rclpy
        previous.clear()
    try:
        yield stop if previous else None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def handler_options(stop: list[int] | None) -> Any:
    """``rclpy.init``'s ``signal_handler_options`` for :func:`stop_signals`' result."""
    from rclpy.signals import SignalHandlerOptions

    return SignalHandlerOptions.NO if stop is not None else SignalHandlerOptions.ALL
