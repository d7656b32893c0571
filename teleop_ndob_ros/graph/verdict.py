"""The verdict of a run: ``ok``, ``degraded`` or ``failed``, with one line per cause.

A run can complete every step and still have controlled nothing (every slave state
rejected), lost data (a recorder that stalled) or been fought by an outsider (rejections,
watchdog trips). :func:`judge` turns what the run knows at its end into a :class:`Verdict`:

* **failed** (exit 1): the run itself failed (a dead node, a stalled step, a write error:
  :attr:`RunFacts.error`); no command was ever published; the slave stream stopped for
  longer than the TTC's ``state_timeout_s`` and did not come back before the end, or paused
  for longer than :attr:`Thresholds.max_stream_gap_s`; a node rejected more than
  :attr:`Thresholds.max_reject_share` of the messages of one input topic; the run ended with
  fewer than :attr:`Thresholds.min_samples_share` of its planned commands; the recorder holds
  fewer messages of a topic than its publisher says it published.
* **degraded** (exit 0, or 3 with ``--strict``): a node rejected more than
  :attr:`Thresholds.degraded_reject_share` of an input; a watchdog tripped; a callback
  raised; the slave stream paused for longer than ``state_timeout_s`` (the TTC stopped
  commanding) and came back.

The facts come from each node's last ``diagnostics`` status (``published.<topic>``,
``received.<topic>``, ``rejected.<topic>.<reason>``, ``watchdog_trips``, ``exceptions.*``,
see :mod:`teleop_ndob_ros.nodes.diagnostics`), the recorder's per-topic counts and a
:class:`StreamWatch` on the slave state. This module is plain Python: no rclpy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

OK, DEGRADED, FAILED = 'ok', 'degraded', 'failed'
#: ``run``'s exit status for a degraded run under ``--strict`` (1 is failed, 2 a usage error).
EXIT_DEGRADED = 3
_NS = 1_000_000_000


class ThresholdError(ValueError):
    """A verdict threshold outside its range; names the option and the value."""


@dataclass(frozen=True)
class Thresholds:
    """When a run is degraded or failed (shares are fractions in [0, 1]).

    :param max_reject_share: failed when a node rejected more than this share of the
        messages it received on one topic.
    :param degraded_reject_share: degraded when a node rejected more than this share of
        one input (0: any rejection).
    :param min_samples_share: failed when the run published fewer than this share of its
        planned commands (``duration_s * rate_hz``).
    :param max_stream_gap_s: realtime: failed when the slave stream paused longer than this
        (s); a shorter pause beyond the TTC's ``state_timeout_s`` is degraded, so that a
        busy machine's hiccup is reported without failing the run.
    """

    max_reject_share: float = 0.1
    degraded_reject_share: float = 0.0
    min_samples_share: float = 0.5
    max_stream_gap_s: float = 1.0

    def __post_init__(self) -> None:
        g = self.max_stream_gap_s
        if not (isinstance(g, int | float) and math.isfinite(g) and g > 0):
            raise ThresholdError(f'--max-stream-gap {g}: expected a positive number of s')
        for name in ('max_reject_share', 'degraded_reject_share', 'min_samples_share'):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                opt = '--' + name.replace('_', '-')
                raise ThresholdError(f'{opt} {v}: expected a share in [0, 1]')
        if self.degraded_reject_share > self.max_reject_share:
            raise ThresholdError(
                f'--degraded-reject-share {self.degraded_reject_share} is above '
                f'--max-reject-share {self.max_reject_share}: expected at most it')


@dataclass(frozen=True)
class Finding:
    """One cause of a degraded or failed verdict.

    :param severity: ``failed`` or ``degraded``.
    :param cause: a stable key (``run_error``, ``no_command``, ``slave_stopped``,
        ``rejections``, ``short_run``, ``recorder_loss``, ``watchdog``, ``exceptions``,
        ``restarted``).
    :param message: one line naming the cause, the node and the figures.
    :param node: the node to blame, where there is one.
    """

    severity: str
    cause: str
    message: str
    node: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {'severity': self.severity, 'cause': self.cause, 'message': self.message,
                'node': self.node}


@dataclass
class Verdict:
    """The run's verdict: :attr:`status` from the worst finding, and the counts behind it.

    :param findings: every cause, failures first.
    :param rejections: per node, ``{'<topic>.<reason>': count}``.
    :param recorder_loss: per topic, messages published but not in the bag.
    :param watchdog_trips: per node.
    """

    findings: list[Finding] = field(default_factory=list)
    rejections: dict[str, dict[str, int]] = field(default_factory=dict)
    recorder_loss: dict[str, int] = field(default_factory=dict)
    watchdog_trips: dict[str, int] = field(default_factory=dict)

    @property
    def status(self) -> str:
        if any(f.severity == FAILED for f in self.findings):
            return FAILED
        return DEGRADED if self.findings else OK

    def summary(self) -> str:
        """One line: the status and the first finding (and how many more)."""
        if not self.findings:
            return 'ok'
        first = self.findings[0].message
        more = len(self.findings) - 1
        return f'{self.status}: {first}' + (f' (and {more} more)' if more else '')

    def as_dict(self) -> dict[str, Any]:
        return {'status': self.status, 'findings': [f.as_dict() for f in self.findings],
                'rejections': self.rejections, 'recorder_loss': self.recorder_loss,
                'watchdog_trips': self.watchdog_trips}

    def as_record(self) -> dict[str, str]:
        """The verdict as string keys for the bag's run record."""
        return {'verdict': self.status,
                'verdict_findings': json.dumps([f.message for f in self.findings]),
                'rejections': json.dumps(self.rejections, sort_keys=True),
                'recorder_loss': json.dumps(self.recorder_loss, sort_keys=True),
                'watchdog_trips': json.dumps(self.watchdog_trips, sort_keys=True)}


class StreamWatch:
    """The longest silence of one stream, from its receive times (ns, one clock).

    Called once per message (in the recorder's take thread): keep it this small.
    """

    __slots__ = ('count', 'first_ns', 'gap_from_ns', 'last_ns', 'max_gap_ns', 'start_ns')

    def __init__(self) -> None:
        #: messages received before this (the go signal) are not watched: a late start is
        #: not a stop; set by the runner at go
        self.start_ns: int | None = None
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.max_gap_ns = 0
        self.gap_from_ns: int | None = None

    def __call__(self, _data: bytes, recv_ns: int) -> None:
        if self.start_ns is None or recv_ns < self.start_ns:
            return
        last = self.last_ns
        if last is None:
            self.first_ns = recv_ns
        elif recv_ns - last > self.max_gap_ns:
            self.max_gap_ns = recv_ns - last
            self.gap_from_ns = last
        self.last_ns = recv_ns
        self.count += 1

    def longest_gap(self) -> tuple[int, int | None]:
        """``(gap_ns, from_ns)`` of the longest silence between two messages."""
        return self.max_gap_ns, self.gap_from_ns

    def trailing_gap(self, end_ns: int) -> tuple[int, int | None]:
        """``(gap_ns, from_ns)`` from the last message to ``end_ns`` (the end of the run)."""
        if self.last_ns is None:
            return 0, None
        return max(0, end_ns - self.last_ns), self.last_ns


@dataclass
class RunFacts:
    """What :func:`judge` looks at.

    :param timing: ``lockstep`` or ``realtime``.
    :param planned_commands: commands a complete run publishes (realtime: at most the TTC's
        ticks, so that periods a busy machine missed do not count).
    :param diagnostics: per node, the values of its last ``diagnostics`` status.
    :param recorded: per absolute topic name, messages in the bag.
    :param error: why the run itself failed (None if it completed).
    :param command_topic: the TTC's command topic (relative name).
    :param state_topic: the slave state topic (relative name).
    :param command_node: the node that publishes commands.
    :param slave_watch: receive times of the slave state (realtime), with ``go_ns`` and
        ``end_ns`` on the same clock.
    :param state_timeout_s: the TTC's ``state_timeout_s``.
    :param watchdog_diagnostics: the statuses to count watchdog trips from: those of the end
        of stepping, since stopping the nodes one by one can trip slave_sim's watchdog
        after the run (default: ``diagnostics``).
    :param restarted: nodes whose process exited during the run (``--allow-restart``): a
        restarted node counts its messages from zero and publishes before the recorder has
        matched it, so its topics' recorder loss cannot be judged (a degraded finding says so).
    :param rejoined: of those, the ones recorded again (:class:`~.readiness.RejoinWatch`),
        with the time from the exit to then (s).
    """

    timing: str
    planned_commands: int
    diagnostics: Mapping[str, Mapping[str, str]]
    recorded: Mapping[str, int]
    error: str | None = None
    command_topic: str = 'slave/effort_controller/commands'
    state_topic: str = 'slave/joint_states'
    command_node: str = 'ttc'
    slave_watch: StreamWatch | None = None
    go_ns: int | None = None
    end_ns: int | None = None
    state_timeout_s: float = 0.1
    interrupted: bool = False
    watchdog_diagnostics: Mapping[str, Mapping[str, str]] | None = None
    restarted: frozenset[str] = frozenset()
    rejoined: Mapping[str, float] = field(default_factory=dict)


def _int(v: str | None) -> int:
    try:
        return int(v) if v is not None else 0
    except ValueError:
        return 0


def _abs(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def judge(facts: RunFacts, thresholds: Thresholds | None = None) -> Verdict:
    """The verdict of a run from its facts (see the module docstring)."""
    th = thresholds or Thresholds()
    v = Verdict()
    failed: list[Finding] = []
    degraded: list[Finding] = []
    if facts.error:
        failed.append(Finding(FAILED, 'run_error', facts.error.split('\n', 1)[0]))
    published: dict[str, int] = {}
    unjudged: set[str] = set()  # topics of restarted nodes: no loss judged
    for node in sorted(facts.restarted):
        back = facts.rejoined.get(node)
        again = (f'recorded again {back:.1f} s after it exited' if back is not None
                 else 'not recorded again before the end')
        degraded.append(Finding(DEGRADED, 'restarted',
                                f'{node} exited during the run (--allow-restart), {again}: '
                                "the recorder's loss on its topics is not judged", node))
    for node, vals in sorted(facts.diagnostics.items()):
        rej: dict[str, int] = {}
        for key, value in vals.items():
            if key.startswith('published.'):
                topic = key[len('published.'):]
                published[topic] = published.get(topic, 0) + _int(value)
                if node in facts.restarted:
                    unjudged.add(topic)
            elif key.startswith('rejected.'):
                rej[key[len('rejected.'):]] = _int(value)
        if rej:
            v.rejections[node] = rej
            _judge_rejections(node, vals, rej, th, failed, degraded)
        wd = (facts.watchdog_diagnostics if facts.watchdog_diagnostics is not None
              else facts.diagnostics).get(node, {})
        trips = _int(wd.get('watchdog_trips'))
        if trips:
            v.watchdog_trips[node] = trips
            degraded.append(Finding(DEGRADED, 'watchdog', f'{node}: the watchdog tripped '
                                    f'{trips} time(s): no valid command in time', node))
        exc = sum(_int(x) for k, x in vals.items() if k.startswith('exceptions.'))
        if exc:
            degraded.append(Finding(DEGRADED, 'exceptions',
                                    f'{node}: {exc} callback(s) raised (see its log)', node))
    commands = published.get(facts.command_topic)
    if commands is None:  # the TTC's diagnostics never arrived: the bag's count
        commands = facts.recorded.get(_abs(facts.command_topic), 0)
    if commands == 0 and not facts.interrupted:
        failed.append(Finding(FAILED, 'no_command',
                              f'no command was ever published on {facts.command_topic}',
                              facts.command_node))
    elif (facts.error is None and not facts.interrupted and facts.planned_commands > 0
          and commands < th.min_samples_share * facts.planned_commands):
        failed.append(Finding(
            FAILED, 'short_run',
            f'the run ended far short of its planned samples: {commands} of '
            f'{facts.planned_commands} commands ({100.0 * commands / facts.planned_commands:.1f}'
            f' %, expected at least {100.0 * th.min_samples_share:g} %)', facts.command_node))
    for topic, n_pub in sorted(published.items()):
        if topic in unjudged:
            continue
        n_rec = facts.recorded.get(_abs(topic))
        if n_rec is not None and n_rec < n_pub:
            v.recorder_loss[topic] = n_pub - n_rec
    if v.recorder_loss:
        worst = max(v.recorder_loss, key=lambda t: v.recorder_loss[t])
        failed.append(Finding(
            FAILED, 'recorder_loss',
            f'the recorder lost data: {worst} has {facts.recorded.get(_abs(worst), 0)} '
            f'messages in the bag of {published[worst]} published '
            f'({v.recorder_loss[worst]} lost; {len(v.recorder_loss)} topic(s) short)',
            'recorder'))
    if (facts.timing == 'realtime' and facts.slave_watch is not None
            and facts.state_topic not in v.recorder_loss and facts.go_ns is not None):
        _judge_stream(facts, th, failed, degraded)
    v.findings = failed + degraded
    return v


def _judge_stream(facts: RunFacts, th: Thresholds, failed: list[Finding],
                  degraded: list[Finding]) -> None:
    w = facts.slave_watch
    assert w is not None and facts.go_ns is not None
    limit_ns = facts.state_timeout_s * _NS
    why = f"longer than the TTC's state_timeout_s = {facts.state_timeout_s:g} s"
    if facts.end_ns is not None:
        gap, start = w.trailing_gap(facts.end_ns)
        if start is not None and gap > limit_ns:
            failed.append(Finding(
                FAILED, 'slave_stopped',
                f'the slave stream {facts.state_topic} stopped at t = '
                f'{(start - facts.go_ns) / _NS:.3f} s and did not come back ({gap / _NS:.3f} s '
                f'to the end of the run, {why})'))
            return
    gap, start = w.longest_gap()
    if start is None or gap <= limit_ns:
        return
    text = (f'the slave stream {facts.state_topic} stopped at t = '
            f'{(start - facts.go_ns) / _NS:.3f} s for {gap / _NS:.3f} s ({why}')
    if gap > th.max_stream_gap_s * _NS:
        failed.append(Finding(FAILED, 'slave_stopped',
                              text + f'; more than {th.max_stream_gap_s:g} s)'))
    else:
        degraded.append(Finding(DEGRADED, 'slave_paused', text + ')'))


def _judge_rejections(node: str, vals: Mapping[str, str], rej: Mapping[str, int],
                      th: Thresholds, failed: list[Finding], degraded: list[Finding]) -> None:
    per_topic: dict[str, dict[str, int]] = {}
    for key, n in rej.items():
        topic, _, reason = key.rpartition('.')
        per_topic.setdefault(topic, {})[reason] = n
    for topic, reasons in sorted(per_topic.items()):
        n_rej = sum(reasons.values())
        n_in = max(_int(vals.get(f'received.{topic}')), n_rej)
        share = n_rej / n_in if n_in else 1.0
        by = ', '.join(f'{r} {n}' for r, n in sorted(reasons.items(), key=lambda x: -x[1]))
        text = (f'{node} rejected {n_rej} of {n_in} messages on {topic} '
                f'({100.0 * share:.1f} %): {by}')
        if share > th.max_reject_share:
            failed.append(Finding(FAILED, 'rejections',
                                  text + f' (more than {100.0 * th.max_reject_share:g} %)',
                                  node))
        elif share > th.degraded_reject_share:
            degraded.append(Finding(DEGRADED, 'rejections', text, node))
