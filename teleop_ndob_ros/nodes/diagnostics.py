"""What a node says about itself: one ``DiagnosticStatus`` named after the node on
``diagnostics``, ~2 Hz in realtime, every 1 s of sim time in lockstep, and a final one at
shutdown; with the node's traffic counters.

``published.<topic>`` and ``received.<topic>`` in the diagnostics let the runner check the
bag against what each node says it sent (a recorder that lost data) and put a node's
rejections in proportion to its inputs; ``matched.<topic>`` (subscriptions matched with
each of its publishers) lets it see, before stepping, that every pair is connected.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration

from .. import topics
from ..core.grid import NS_PER_S
from .convert import wire_form
from .qos import pub_qos
from .timing import ClockedNode

#: realtime diagnostics period (s).
DIAGNOSTICS_PERIOD_S = 0.5
#: lockstep, before the first /clock: diagnostics this often (s), so the runner can see
#: that every publisher of the node is matched (``matched.<topic>``) before stepping.
READY_PERIOD_S = 0.25
#: lockstep: an input refused for its content is published at once, then at most this
#: often (wall s): the runner ends a step that waits for that input (graph/run.py).
REFUSAL_PERIOD_S = 0.2


class DiagnosedNode(ClockedNode):
    """Counted publishers and subscriptions, and the node's ``DiagnosticStatus``."""

    def init_diagnostics(self) -> None:
        """The diagnostics publisher and timers (after :meth:`init_clock`)."""
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name,
                                               pub_qos(topics.DIAGNOSTICS))
        self._diag_every_k = max(1, int(round(self.grid.rate_hz)))  # samples per second
        self._diag_timer: Any = None
        self._ready_timer: Any = None
        if self.lockstep:
            self._ready_timer = self.create_timer(
                READY_PERIOD_S, self.guarded('diagnostics', self._on_ready_timer),
                clock=self._steady)
        if not self.lockstep:
            self._diag_timer = self.create_timer(
                DIAGNOSTICS_PERIOD_S, self.guarded('diagnostics', self.publish_diagnostics),
                clock=self._steady)

    def own_timers(self) -> list[Any]:
        return [*super().own_timers(), self._diag_timer, self._ready_timer]

    # -- traffic counters -----------------------------------------------------------------
    def create_publisher(self, msg_type: Any, topic: str, *args: Any, **kwargs: Any) -> Any:
        pub = super().create_publisher(msg_type, topic, *args, **kwargs)
        counters = self.__dict__.get('counters')  # None while rclpy's Node.__init__ runs
        if counters is not None and topic != topics.DIAGNOSTICS.name:
            key = f'published.{topic}'
            counters[key] = 0
            self.__dict__.setdefault('_matched_pubs', {})[topic] = pub
            publish = pub.publish

            def counted(msg: Any) -> None:
                publish(wire_form(msg))  # a writer's message as its bytes (nodes/convert.py)
                counters[key] += 1
            pub.publish = counted  # type: ignore[method-assign]
        return pub

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[..., None],
                            *args: Any, **kwargs: Any) -> Any:
        counters = self.__dict__.get('counters')
        if counters is None:
            return super().create_subscription(msg_type, topic, callback, *args, **kwargs)
        key = f'received.{topic}'
        counters[key] = 0
        guarded_as = getattr(callback, 'guarded_as', None)
        if guarded_as is not None:  # a guarded callback counts too: one call per message
            return super().create_subscription(
                msg_type, topic, self.guarded(*guarded_as, count=key), *args, **kwargs)

        def counted(*cb_args: Any) -> None:
            counters[key] += 1
            callback(*cb_args)
        return super().create_subscription(msg_type, topic, counted, *args, **kwargs)

    # -- when -----------------------------------------------------------------------------
    def _on_ready_timer(self) -> None:
        if self.clock_k is not None:
            self._ready_timer.cancel()  # stepping: the per-second diagnostics take over
            return
        self.publish_diagnostics()

    def on_refusal(self) -> None:
        # lockstep: the step this input belonged to waits for it; say so now, not at the
        # next whole second of sim time (which that step would never reach)
        if not self.lockstep:
            return
        now = time.monotonic()
        if now - self.__dict__.get('_refusal_said', -math.inf) >= REFUSAL_PERIOD_S:
            self._refusal_said = now
            self.publish_diagnostics()

    def on_clock_done(self, k: int) -> None:
        if k > 0 and k % self._diag_every_k == 0:
            self.publish_diagnostics()

    # -- what -----------------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, str]:
        """Node-specific diagnostics keys (override and extend)."""
        return {}

    def publish_diagnostics(self, *, final: bool = False) -> None:
        """Publish one DiagnosticStatus with timing, rejections, counters and node keys
        (``final: true`` on the last one, at shutdown)."""
        st = DiagnosticStatus()
        st.name = self.get_name()
        st.hardware_id = 'teleop_ndob_ros'
        values = self.stats.summary(realtime=not self.lockstep)
        values['timing'] = self.common.timing
        if self.lockstep:
            values['sim_time_s'] = f'{self.sim_now_ns / 1e9:.6f}'
        elif self.start_ros_ns is not None:
            values['scenario_time_s'] = f'{self.t_at(self.ros_now_ns()):.6f}'
        values.update(self.diagnostic_values())
        values.update({k: str(v) for k, v in sorted(self.counters.items())})
        for topic, pub in self.__dict__.get('_matched_pubs', {}).items():
            values[f'matched.{topic}'] = str(pub.get_subscription_count())
        values.update({k: str(v) for k, v in sorted(self.rejected.items())})
        if self.last_refusal is not None:
            topic, reason, detail, at_ns = self.last_refusal
            values.update({'refused.topic': topic, 'refused.reason': reason,
                           'refused.detail': detail,
                           'refused.sim_time_s': f'{at_ns / NS_PER_S:.9f}'})
        if final:
            values['final'] = 'true'
        if self.fatal_error is not None:
            st.level = DiagnosticStatus.ERROR
            st.message = self.fatal_error
            values['fatal'] = self.fatal_error
        elif self.rejected or any(k.startswith('exceptions.') for k in self.counters):
            st.level = DiagnosticStatus.WARN
            st.message = f'{sum(self.rejected.values())} input(s) rejected'
        else:
            st.level = DiagnosticStatus.OK
            st.message = 'ok'
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        s, ns = divmod(self.sim_now_ns, NS_PER_S)
        arr.header.stamp.sec = s
        arr.header.stamp.nanosec = ns
        arr.status = [st]
        self._diag_pub.publish(arr)

    def publish_final_diagnostics(self) -> None:
        """At shutdown: the final diagnostics, then wait until the subscribers acknowledged
        what was sent, so a recorder's bag holds every message the final
        ``published.<topic>`` counts."""
        with contextlib.suppress(Exception):  # shutting down: best effort
            if self.context.ok():
                self.publish_diagnostics(final=True)
                for pub in (*self.__dict__.get('_matched_pubs', {}).values(), self._diag_pub):
                    if pub.get_subscription_count() > 0:
                        pub.wait_for_all_acked(Duration(seconds=0.5))
