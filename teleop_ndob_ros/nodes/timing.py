"""The sample grid, the clock and the timer of a node, and its timing statistics.

* **time** (lockstep): sample ``k`` has scenario time ``t_k = grid.t_of(k)`` and ROS stamp
  ``grid.stamp_of(k)`` (:class:`~teleop_ndob_ros.core.grid.SampleGrid`: ``start_time_ns +
  k period_ns``); physics never reads the wall clock.
* **lockstep**: the coordinator's ``/clock`` (stamp of sample k) is the only trigger;
  :meth:`ClockedNode.on_clock_step` runs for each new k, data callbacks do the rest.
* **realtime**: the ROS clock (system time, no ``use_sim_time``), as a ros2_control driver
  and its ``joint_state_broadcaster`` use. Every stamp a node writes is its clock's ``now``.
  ``/clock`` is lockstep's alone: realtime needs no go signal. The rig's own nodes agree on
  scenario t = 0 of the profiles (human force, disturbance) through the latched
  ``rig/start_time`` (``builtin_interfaces/Time``, TRANSIENT_LOCAL, published once by the
  runner, a quarter second ahead: the coordinator's ``REALTIME_START_LEAD_S``), so a node
  started mid-run learns it at once. On it a steady-clock timer at ``rate_hz`` starts; its
  ticks before the start time do nothing, so the start-up of every node is over before the
  first period counts. From then each tick calls :meth:`ClockedNode.on_tick` with the ROS
  time ``now`` and the previous tick's; a late tick covers the true elapsed time (and
  counts the periods it missed).
  Input stamps are checked against the node's own clock: finite, strictly increasing per
  topic, at most :data:`~.safety.FUTURE_TOLERANCE_S` ahead of ``now``; any rate, phase,
  jitter or late start is accepted.
* **a realtime process** (:func:`prepare_realtime_process`, called by every realtime node
  once it is built and by the runner before the go): the start-up's garbage collected and
  the rest frozen out of the collector, and a short GIL switch interval, so neither a full
  collection nor another thread of the process (the recorder's writer in ``single``) holds
  a tick up for milliseconds (docs/performance.md, "Why periods were missed").
"""

from __future__ import annotations

import gc
import sys
import time
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.clock import Clock, ClockType  # type: ignore[attr-defined]
from rosgraph_msgs.msg import Clock as ClockMsg

from .. import topics
from ..core.grid import NS_PER_S, OffGridError, SampleGrid
from ..params import CommonParams
from .convert import BadInputError, StampCheck, clock_ns_from_cdr
from .qos import sub_qos
from .safety import FUTURE_TOLERANCE_S, SafeNode

_NS = NS_PER_S
#: the GIL switch interval of a realtime process (s; Python's default is 5 ms): how long a
#: thread that wants the GIL waits before the holder must give it up
REALTIME_SWITCH_INTERVAL_S = 0.0005


def prepare_realtime_process() -> None:
    """Make this process fit for a realtime loop; call it after start-up, before the
    loop's first tick (again after more start-up: each call freezes what is new).

    * ``gc.collect()`` then ``gc.freeze()``: every object of the start-up (modules, nodes,
      numpy, rclpy) moves to the permanent generation, so a later full collection walks
      only what the run itself allocates. Measured in ``single`` before: a gen-2 collection
      of 30-80 ms every few seconds, each a run of missed periods.
    * ``sys.setswitchinterval`` (:data:`REALTIME_SWITCH_INTERVAL_S`): a thread holding the
      GIL in pure Python (the recorder closing a 1 s chunk: 9-35 ms at 125 Hz) must give
      it to the thread running the timers within 0.5 ms instead of Python's 5 ms, every
      time that thread asks again.
    """
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)


class TimingStats:
    """Tick intervals and input ages in preallocated ring buffers (ns)."""

    def __init__(self, period_ns: int, size: int = 4096) -> None:
        self.period_ns = period_ns
        self._intervals = np.zeros(size, dtype=np.int64)
        self._ages = np.zeros(size, dtype=np.int64)
        self._ni = 0
        self._na = 0
        self.ticks = 0
        self.missed_deadlines = 0
        self.skipped_samples = 0
        self._last_ns: int | None = None
        self._last_due_ns: int | None = None

    def tick(self, now_ns: int, *, realtime: bool = False, due_ns: int | None = None) -> None:
        """One tick (realtime) or step (lockstep) at steady time ``now_ns``.

        In realtime the periods skipped since the previous tick are counted: with
        ``due_ns``, the timer's own grid time of this tick (``now`` + the time until its
        next call - one period), ``m`` periods between two due times skipped ``m - 1``: a
        tick late within its period is no miss. Without it, an interval of ``m`` periods
        (rounded) between two ticks."""
        self.ticks += 1
        if self._last_ns is not None:
            iv = now_ns - self._last_ns
            self._intervals[self._ni % self._intervals.size] = iv
            self._ni += 1
            if due_ns is not None and self._last_due_ns is not None:
                span = due_ns - self._last_due_ns
            else:
                span = iv
            skipped = (span + self.period_ns // 2) // self.period_ns - 1
            if realtime and skipped > 0:
                self.missed_deadlines += 1
                self.skipped_samples += skipped
        self._last_ns = now_ns
        self._last_due_ns = due_ns

    def age(self, age_ns: int) -> None:
        """The age of an input at the moment it was used."""
        self._ages[self._na % self._ages.size] = age_ns
        self._na += 1

    def summary(self, *, realtime: bool) -> dict[str, str]:
        out = {'ticks': str(self.ticks)}
        iv = self._intervals[:min(self._ni, self._intervals.size)]
        if iv.size:
            us = iv / 1e3
            out['period_mean_us'] = f'{us.mean():.1f}'
            out['period_p99_us'] = f'{np.percentile(us, 99):.1f}'
            out['period_max_us'] = f'{us.max():.1f}'
            if realtime:
                jit = np.abs(iv - self.period_ns) / 1e3
                out['jitter_p99_us'] = f'{np.percentile(jit, 99):.1f}'
        if realtime:
            out['missed_deadlines'] = str(self.missed_deadlines)
            out['skipped_samples'] = str(self.skipped_samples)
            ag = self._ages[:min(self._na, self._ages.size)]
            if ag.size:
                out['input_age_p99_us'] = f'{np.percentile(ag / 1e3, 99):.1f}'
                out['input_age_max_us'] = f'{ag.max() / 1e3:.1f}'
        return out


class ClockedNode(SafeNode):
    """A node on the run's sample grid: ``/clock`` steps (lockstep) or a steady timer from
    ``rig/start_time`` on (realtime); see the module docstring."""

    #: realtime: run the steady timer (False: an event-driven node, no ticks)
    uses_timer: bool = True
    common: CommonParams

    def init_clock(self, common: CommonParams) -> None:
        """The grid and clock state of the run ``common`` describes."""
        #: the run's samples: ``stamp_of(k)``, ``t_of(k)``, ``k_of(stamp)``, ``steps``
        self.grid = SampleGrid.of(common.rate_hz, common.duration_s, common.start_time_s)
        self.period_ns = self.grid.period_ns
        self.h_s = self.grid.h_s
        self.start_ns = self.grid.start_ns
        self.n_steps = self.grid.steps
        self.lockstep = common.timing == 'lockstep'
        self.future_tolerance_ns = max(int(FUTURE_TOLERANCE_S * 1e9), 2 * self.period_ns)
        self.stats = TimingStats(self.period_ns)
        self._clock_check = StampCheck('clock')
        self.clock_k: int | None = None  # lockstep: the latest /clock sample
        #: realtime: ROS time (ns) of scenario t = 0, from rig/start_time; None before it
        self.start_ros_ns: int | None = None
        self.tick_ns: int | None = None  # realtime: ROS time of the latest tick
        self._timer: Any = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        clock = self.get_clock()
        #: realtime on system time (the ROS clock not driven by /clock: ``use_sim_time``
        #: false when the node starts, as the runner's realtime runs have it)
        self._system_time = (not self.lockstep and clock.clock_type == ClockType.ROS_TIME
                             and not getattr(clock, 'ros_time_is_active', True))

    def subscribe_trigger(self) -> None:
        """Subscribe ``/clock`` (lockstep) or ``rig/start_time`` (realtime)."""
        if self.lockstep:
            self.create_subscription(ClockMsg, topics.CLOCK.name,
                                     self.guarded(topics.CLOCK.name, self._on_clock),
                                     sub_qos(topics.CLOCK), raw=True)
        else:
            self.create_subscription(TimeMsg, topics.RIG_START.name,
                                     self.guarded(topics.RIG_START.name, self._on_start),
                                     sub_qos(topics.RIG_START), raw=True)
            prepare_realtime_process()

    def own_timers(self) -> list[Any]:
        return [self._timer, *super().own_timers()]

    # -- time ----------------------------------------------------------------------------
    def stamp_of(self, k: int) -> int:
        """ROS stamp (ns) of sample ``k``."""
        return self.grid.stamp_of(k)

    def t_of(self, k: int) -> float:
        """Scenario time (s) of sample ``k``, as the offline simulator computes it."""
        return self.grid.t_of(k)

    def k_of(self, stamp_ns: int, field: str = 'header.stamp') -> int:
        """The sample index of a stamp on the node's grid.

        :raises BadInputError: (``off_grid``) for a stamp before sample 0 or between samples.
        """
        try:
            return self.grid.k_of(stamp_ns)
        except OffGridError as exc:
            raise BadInputError(field, 'off_grid', f'{field}: {exc}') from None

    def t_at(self, stamp_ns: int) -> float:
        """Realtime: the scenario time (s) of a ROS time, 0 at ``rig/start_time``."""
        return (stamp_ns - (self.start_ros_ns or 0)) / 1e9

    def t_of_stamp(self, stamp_ns: int) -> float:
        """The scenario time (s) of a message stamp, for messages: lockstep
        ``(stamp - start_time) / 1e9``, realtime :meth:`t_at`."""
        if self.lockstep:
            return self.grid.t_of_stamp(stamp_ns)
        return self.t_at(stamp_ns)

    def ros_now_ns(self) -> int:
        """The node clock's ``now`` (ns): system time in realtime.

        A ROS-time clock that is not driven by ``/clock`` (``use_sim_time`` false when the
        node started, as in every realtime run) reads ``CLOCK_REALTIME``, which is what
        ``time.time_ns`` reads, at a fraction of the cost (``Clock.now`` builds a ``Time``:
        6-12 us, on every tick and every input's stamp check, about 10 times a period)."""
        if self._system_time:
            return time.time_ns()
        return self.get_clock().now().nanoseconds

    @property
    def sim_now_ns(self) -> int:
        """The node's time (ns): the latest /clock sample in lockstep (sample 0 before
        one); the node's ROS clock in realtime."""
        if self.lockstep:
            return self.stamp_of(0 if self.clock_k is None else self.clock_k)
        return self.ros_now_ns()

    # -- triggering ----------------------------------------------------------------------
    def _on_clock(self, data: bytes) -> None:  # lockstep only
        stamp = clock_ns_from_cdr(data)
        self.check_stamp_clock(stamp)
        k = self.k_of(stamp, 'clock')
        self._clock_check.accept(stamp)
        self.clock_k = k
        self.on_clock_step(k)
        self.on_clock_done(k)

    def check_stamp_clock(self, stamp: int) -> None:
        self._clock_check.check(stamp, None, 0)

    def _on_start(self, data: bytes) -> None:
        # Realtime: the latched start time of the run. A node started mid-run gets it at
        # once (TRANSIENT_LOCAL); a second, different one (a new run on the same domain) is
        # not believed: the profiles would jump.
        start = clock_ns_from_cdr(data)
        if self.start_ros_ns is not None:
            if start != self.start_ros_ns:
                raise BadInputError(topics.RIG_START.name, 'restart',
                                    f'{topics.RIG_START.name}: already started at '
                                    f'{self.start_ros_ns / _NS:.9f} s, got {start / _NS:.9f} s')
            return
        self.start_ros_ns = start
        now = self.ros_now_ns()
        self.get_logger().info(  # type: ignore[no-untyped-call]
            f'realtime: {self.common.rate_hz:g} Hz on the ROS clock, '
            f'scenario t = {self.t_at(now):.3f} s now')
        if self.uses_timer:
            self._timer = self.create_timer(self.h_s, self.guarded('timer', self._on_timer),
                                            clock=self._steady)
            self._on_timer()

    def _on_timer(self) -> None:
        now = self.ros_now_ns()
        prev = self.tick_ns
        if prev is None and self.start_ros_ns is not None and now < self.start_ros_ns:
            return  # before the run's start time: the rig is still starting
        if prev is not None and now <= prev:
            return  # the system clock stepped back (NTP): wait until it passes the last tick
        steady = time.monotonic_ns()
        self.stats.tick(steady, realtime=True, due_ns=self._due_ns(steady))
        self.tick_ns = now
        self.on_tick(now, prev, time.monotonic_ns())

    def _due_ns(self, steady_ns: int) -> int | None:
        """The steady time this tick was due on the timer's grid (rcl moves the next call
        on by whole periods), or None outside a timer's call."""
        until = self._timer.time_until_next_call() if self._timer is not None else None
        if until is None:
            return None
        return steady_ns + int(until) - self.period_ns

    def on_clock_step(self, k: int) -> None:
        """Lockstep: ``/clock`` reached sample ``k`` (each k once, increasing)."""

    def on_clock_done(self, k: int) -> None:
        """Lockstep: after :meth:`on_clock_step` of sample ``k`` (:mod:`.diagnostics`)."""

    def on_tick(self, stamp_ns: int, prev_ns: int | None, steady_ns: int) -> None:
        """Realtime: a tick at ROS time ``stamp_ns`` (``prev_ns`` the previous tick's, or
        None on the first); ``steady_ns`` is the steady clock, for input ages only."""

    def step_done(self) -> None:
        """Lockstep: record one processed step for the timing statistics."""
        self.stats.tick(time.monotonic_ns())
