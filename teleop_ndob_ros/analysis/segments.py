"""The gain sets in force over a recorded run, from its ``/parameter_events``.

A live retune (``ros2 param set /ndob L ...``, an ``AsyncParameterClient``) makes the node
publish an ``rcl_interfaces/msg/ParameterEvent``; the recorder records that topic, so a bag
says which gains acted when. :func:`gain_changes` reads the events of the gain parameters
(:data:`GAIN_PARAMETERS`: ``L`` of ``ndob``, ``p1``/``p2`` of ``ttc``), and
:func:`split_segments` cuts the aligned samples of a run where the gains change.

Time of a change: the recorder's receive time (``log_time``) of the event, compared with the
receive times of the reference samples (``master/joint_states``). Both come from the same
recorder clock in every timing (sim time in lockstep, the ROS clock in realtime), whatever
clock the nodes stamp with. A sample received at or before the event belongs to the old
gains, the first one received after it to the new ones; the node applies the gains to its
next sample, so the boundary is exact to within one sample.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .. import topics as tp
from ..bag.errors import BagReadError
from ..bag.reader import BagReader
from ..params import RigParams

#: Per node name (the last part of its fully qualified name): its gain parameters.
GAIN_PARAMETERS: dict[str, tuple[str, ...]] = {'ndob': ('L',), 'ttc': ('p1', 'p2')}
#: ``rcl_interfaces/msg/ParameterType.PARAMETER_DOUBLE_ARRAY``.
_DOUBLE_ARRAY = 8


@dataclass(frozen=True)
class Gains:
    """One gain set: the observer's ``L`` (eq. 9) and the controller's ``p1``, ``p2``
    (eq. 28), each a flat row-major 2x2 matrix (1/s, 1/s²)."""

    L: tuple[float, ...]
    p1: tuple[float, ...]
    p2: tuple[float, ...]

    @classmethod
    def of(cls, rig: RigParams) -> Gains:
        return cls(L=tuple(rig.ndob.L), p1=tuple(rig.ttc.p1), p2=tuple(rig.ttc.p2))

    def applied_to(self, rig: RigParams) -> RigParams:
        """``rig`` with these gains (for the bounds (19) and (36) of a segment)."""
        if self == Gains.of(rig):
            return rig
        return dataclasses.replace(
            rig, ndob=dataclasses.replace(rig.ndob, L=self.L),
            ttc=dataclasses.replace(rig.ttc, p1=self.p1, p2=self.p2))

    def as_dict(self) -> dict[str, list[float]]:
        return {'L': list(self.L), 'p1': list(self.p1), 'p2': list(self.p2)}


@dataclass(frozen=True)
class GainChange:
    """An accepted change of gain parameters, as recorded.

    :param log_ns: the recorder's receive time of the event, ns.
    :param node: the node's fully qualified name (``/ndob``).
    :param values: parameter name -> its new flat value.
    """

    log_ns: int
    node: str
    values: dict[str, tuple[float, ...]]


@dataclass(frozen=True)
class Segment:
    """A run of aligned samples ``[start, stop)`` under one gain set.

    :param since: what set the gains (``run record``, or the node, parameters and time).
    """

    gains: Gains
    start: int
    stop: int
    since: str


def gain_changes(reader: BagReader) -> list[GainChange]:
    """The gain changes in the bag's ``/parameter_events``, in receive order (``[]`` when
    the bag has no such topic, e.g. an offline run)."""
    try:
        reader.resolve_topic(tp.PARAMETER_EVENTS.name)
    except BagReadError:
        return []
    out = []
    for m in reader.messages([tp.PARAMETER_EVENTS.name]):
        ev = reader.deserialize(m)
        names = GAIN_PARAMETERS.get(str(ev.node).rsplit('/', 1)[-1])
        if not names:
            continue
        values = {p.name: tuple(float(x) for x in p.value.double_array_value)
                  for p in (*ev.new_parameters, *ev.changed_parameters)
                  if p.name in names and p.value.type == _DOUBLE_ARRAY}
        if values:
            out.append(GainChange(log_ns=int(m.log_time_ns), node=str(ev.node),
                                  values=values))
    out.sort(key=lambda c: c.log_ns)
    return out


def split_segments(initial: Gains, changes: Sequence[GainChange], ref_log_ns: npt.ArrayLike,
                   t_s: npt.ArrayLike, *, since: str = 'run record') -> list[Segment]:
    """Cut ``N`` aligned samples into segments of constant gains.

    :param initial: the gains at the start (the run record's).
    :param changes: from :func:`gain_changes`.
    :param ref_log_ns: (N,) receive times of the aligned reference samples, ns.
    :param t_s: (N,) their scenario times, s (for the ``since`` text).
    :return: at least one segment; consecutive segments have different gains. A change
        received before the first sample replaces the initial gains.
    """
    log = np.maximum.accumulate(np.asarray(ref_log_ns, dtype=np.int64))
    t = np.asarray(t_s, dtype=float)
    n = int(log.shape[0])
    segs = [Segment(initial, 0, n, since)]
    for ch in changes:
        cur = segs[-1]
        new = dataclasses.replace(cur.gains, **ch.values)
        if new == cur.gains:
            continue  # a declaration or a set to the same value
        at = int(np.searchsorted(log, ch.log_ns, side='right'))
        what = f'{ch.node} set {", ".join(sorted(ch.values))}'
        if at >= n:
            break  # after the last sample
        if at <= cur.start:  # no sample under the current gains: replace them
            segs[-1] = Segment(new, cur.start, n, f'{what} before t = {t[cur.start]:.6g} s')
        else:
            segs[-1] = Segment(cur.gains, cur.start, at, cur.since)
            segs.append(Segment(new, at, n, f'{what} at t = {t[at]:.6g} s'))
    return segs


def in_window(segments: Sequence[Segment], t_s: npt.ArrayLike, t_from_s: float
              ) -> list[Segment]:
    """The segments with at least one sample at ``t >= t_from_s``."""
    t = np.asarray(t_s, dtype=float)
    return [s for s in segments if s.stop > s.start and t[s.stop - 1] >= t_from_s - 1e-12]


def matrix_text(flat: Sequence[float]) -> str:
    """A flat square matrix as ``100 I``, ``diag(1, 2)`` or ``[a b; c d]``."""
    a = np.asarray(flat, dtype=float)
    n = int(round(len(a) ** 0.5))
    m = a.reshape(n, n)

    def f(x: float) -> str:
        return f'{x:g}'
    if np.all(m == np.diag(np.diag(m))):
        d = np.diag(m)
        return f'{f(d[0])} I' if np.all(d == d[0]) else f'diag({", ".join(f(x) for x in d)})'
    return '[' + '; '.join(' '.join(f(x) for x in row) for row in m) + ']'


def describe(segments: Sequence[Segment], t_s: npt.ArrayLike) -> str:
    """``L = A, p1 = B, p2 = C`` of the given segments; a gain that changes between them is
    shown as ``A → B (t = 5.001 s)``."""
    t = np.asarray(t_s, dtype=float)
    parts = []
    for key in ('L', 'p1', 'p2'):
        vals: list[str] = []
        last = None
        for s in segments:
            v = matrix_text(getattr(s.gains, key))
            if last is None:
                vals.append(v)
            elif v != last:
                vals.append(f'{v} (t = {t[s.start]:.4g} s)')
            last = v
        parts.append(f'{key} = {" → ".join(vals)}')
    return ', '.join(parts)
