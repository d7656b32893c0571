"""No exception reaches the executor, and bad input never reaches the plant.

:class:`SafeNode` wraps every callback (:meth:`SafeNode.guarded`): a
:class:`~.convert.BadInputError` is dropped, counted as ``rejected.<topic>.<reason>`` and
warned about (throttled per topic and reason); a
:class:`~teleop_ndob_ros.core.errors.DivergenceError` is fatal (:meth:`SafeNode.fatal`);
any other exception is counted and logged, never raised into the executor. Input stamps
are checked against the node's own time (:meth:`SafeNode.check_stamp`): finite, strictly
increasing per topic, at most :data:`FUTURE_TOLERANCE_S` ahead.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from rclpy.task import Future

from ..core.errors import DivergenceError
from .convert import BadInputError, StampCheck
from .parameters import LiveParameters

#: stamps further than this beyond the node's time are rejected (s): in lockstep the latest
#: /clock (at least two periods, since a slave sample k+1 can arrive before /clock k+1); in
#: realtime the receiver's ROS clock (a driver on another host: clocks synchronised to
#: better than this, e.g. chrony).
FUTURE_TOLERANCE_S = 0.05
#: a warning for the same (topic, reason) is logged at most this often (s).
WARN_THROTTLE_S = 1.0
#: rejections that cannot be of the sample a lockstep step waits for: a stranger's message
#: (refused for its tag; the rig's own messages carry the run's), one at a stamp the node
#: already took or is past, one before the run started. Any other reason refuses the content
#: of a sample, and in lockstep, where each sample is sent once, the step it belongs to
#: cannot complete (graph/run.py ends it, naming the refusal).
NON_BLOCKING_REASONS = frozenset({'unauthenticated', 'replayed', 'stamp_repeat',
                                  'stamp_backwards', 'not_started'})


class SafeNode(LiveParameters):
    """Guarded callbacks, rejection counts, throttled warnings and the fatal stop.

    In-process users (the runner) watch :attr:`fatal_error` (None while healthy) or
    :attr:`fatal_future` (done with the message when the node stopped on a fatal error), or
    call :meth:`raise_if_fatal`.
    """

    #: how far ahead of the node's time a stamp may be (ns; set by :mod:`.timing`)
    future_tolerance_ns: int

    def init_safety(self) -> None:
        """The state of this layer; called once, right after ``Node.__init__``."""
        self.fatal_error: str | None = None
        self.fatal_future: Future = Future()  # type: ignore[no-untyped-call]
        self.rejected: dict[str, int] = {}
        #: the last input refused for its content (a reason not in
        #: :data:`NON_BLOCKING_REASONS`): topic, reason, the message naming value and
        #: expectation, the node's time (ns)
        self.last_refusal: tuple[str, str, str, int] | None = None
        self.counters: dict[str, int] = {}
        self._warned: dict[tuple[str, str], tuple[float, int]] = {}

    def guarded(self, topic: str, fn: Callable[..., None], *, count: str | None = None
                ) -> Callable[..., None]:
        """``fn`` wrapped so that no exception reaches the executor (see module docstring).

        :param count: a key of :attr:`counters` to increment on every call, fatal or not
            (the traffic counter of a subscription, :mod:`.diagnostics`: one wrapper per
            message, not two).
        """
        counters = self.counters

        def callback(*args: Any) -> None:
            if count is not None:
                counters[count] += 1
            if self.fatal_error is not None:
                return
            try:
                fn(*args)
            except BadInputError as exc:
                self.reject(topic, exc.reason, str(exc))
            except DivergenceError as exc:
                self.fatal(str(exc))
            except Exception as exc:  # a callback must never raise
                self.count(f'exceptions.{topic}')
                self.warn_throttled((topic, 'exception'),
                                    f'{topic}: callback failed: {type(exc).__name__}: {exc}',
                                    error=True)
        callback.guarded_as = (topic, fn)  # type: ignore[attr-defined]
        return callback

    def check_stamp(self, check: StampCheck, stamp_ns: int) -> None:
        """Apply the stamp rules of :class:`~.convert.StampCheck` against sim now."""
        check.check(stamp_ns, self.sim_now_ns, self.future_tolerance_ns)

    def count(self, key: str, by: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + by

    def reject(self, topic: str, reason: str, detail: str) -> None:
        """Count a dropped input as ``rejected.<topic>.<reason>`` and warn (throttled)."""
        key = f'rejected.{topic}.{reason}'
        self.rejected[key] = self.rejected.get(key, 0) + 1
        self.warn_throttled((topic, reason), f'dropped a message on {topic}: {detail}')
        if reason not in NON_BLOCKING_REASONS:
            self.last_refusal = (topic, reason, detail, self.sim_now_ns)
            self.on_refusal()

    def on_refusal(self) -> None:
        """An input was refused for its content (:attr:`last_refusal`); :mod:`.diagnostics`
        says so at once in lockstep."""

    def warn_throttled(self, key: tuple[str, str], message: str, *, error: bool = False
                       ) -> None:
        now = time.monotonic()
        last, suppressed = self._warned.get(key, (-math.inf, 0))
        if now - last < WARN_THROTTLE_S:
            self._warned[key] = (last, suppressed + 1)
            return
        if suppressed:
            message += f' ({suppressed} more like this since the last warning)'
        self._warned[key] = (now, 0)
        log = self.get_logger()  # type: ignore[no-untyped-call]
        (log.error if error else log.warning)(message)

    def fatal(self, message: str) -> None:
        """Stop on a fatal error: log it, stop the timers, publish an ERROR diagnostic and
        complete :attr:`fatal_future` (``main`` then exits non-zero)."""
        if self.fatal_error is not None:
            return
        self.fatal_error = message
        self.get_logger().fatal(f'stopping: {message}')  # type: ignore[no-untyped-call]
        for tm in self.own_timers():
            if tm is not None:
                tm.cancel()
        with contextlib.suppress(Exception):  # the context may be going down
            self.publish_diagnostics()
        if not self.fatal_future.done():  # type: ignore[no-untyped-call]
            self.fatal_future.set_result(message)  # type: ignore[no-untyped-call]

    def raise_if_fatal(self) -> None:
        """:raises DivergenceError: with the node's fatal message, if it stopped on one."""
        if self.fatal_error is not None:
            raise DivergenceError(f'{self.get_name()}: {self.fatal_error}')

    # -- what the layers above provide ------------------------------------------------------
    @property
    def sim_now_ns(self) -> int:
        """The node's time (ns), against which input stamps are checked (:mod:`.timing`)."""
        raise NotImplementedError

    def own_timers(self) -> list[Any]:
        """The node's timers, cancelled by :meth:`fatal` (:mod:`.timing`, :mod:`.diagnostics`)."""
        return []

    def publish_diagnostics(self, *, final: bool = False) -> None:
        """Publish the node's status (:mod:`.diagnostics`)."""
