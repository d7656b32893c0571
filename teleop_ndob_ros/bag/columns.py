"""Whole topics as numpy columns: :class:`JointStateSeries`, :class:`Float64ArraySeries`.

The messages of a topic are located through the chunks' Message Index records
(:mod:`._mcap`), their headers read with one numpy gather per chunk, and their CDR decoded
by :func:`.codec.decode_columns`; no message is deserialized one by one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ._mcap import ChannelRecord, McapFile
from .codec import U8Array, byte_rows, decode_columns

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]

_MSG_HDR_LEN = 31  # opcode, length, channel, sequence, log time, publish time
#: The (chunk bytes, data starts, data lengths) groups of a topic, with log and publish times.
Gathered = tuple[list[tuple[U8Array, I64Array, I64Array]], I64Array, I64Array]


@dataclass(frozen=True)
class JointStateSeries:
    """A ``sensor_msgs/JointState`` topic as columns.

    Unpacks as ``t_ns, names, position, velocity, effort = series``.

    :param t_ns: (N,) log (receive) times, ns.
    :param names: joint names, shared by every message.
    :param position: (N, n) rad or m; (N, 0) when the field is empty.
    :param velocity: (N, n) rad/s or m/s.
    :param effort: (N, n) N m or N.
    :param stamp_ns: (N,) header stamps, ns.
    :param publish_time_ns: (N,) send times, ns.
    """

    t_ns: I64Array
    names: tuple[str, ...]
    position: F64Array
    velocity: F64Array
    effort: F64Array
    stamp_ns: I64Array
    publish_time_ns: I64Array

    def __iter__(self) -> Iterator[Any]:
        return iter((self.t_ns, self.names, self.position, self.velocity, self.effort))


@dataclass(frozen=True)
class Float64ArraySeries:
    """A ``std_msgs/Float64MultiArray`` topic as columns.

    Unpacks as ``t_ns, data = series``.

    :param t_ns: (N,) log (receive) times, ns.
    :param data: (N, m) the ``data`` field of every message.
    :param labels: the layout's dimension labels.
    :param publish_time_ns: (N,) send times, ns.
    """

    t_ns: I64Array
    data: F64Array
    labels: tuple[str, ...]
    publish_time_ns: I64Array

    def __iter__(self) -> Iterator[Any]:
        return iter((self.t_ns, self.data))


def gather(channels: list[tuple[McapFile, ChannelRecord]]) -> Gathered:
    """Where every message of these channels is, with its log and publish times."""
    groups: list[tuple[U8Array, I64Array, I64Array]] = []
    log_parts: list[I64Array] = []
    pub_parts: list[I64Array] = []
    for f, ch in channels:
        for chunk in f.index.chunks:
            if ch.id not in f.chunk_index(chunk):
                continue
            raw, index = f.checked_chunk(chunk)
            rows = index.get(ch.id)
            if rows is None or len(rows) == 0:
                continue
            buf = np.frombuffer(raw, dtype=np.uint8)
            offs = rows[:, 1]
            hdr = byte_rows(buf, offs, _MSG_HDR_LEN - 1, first=1)
            length = np.ascontiguousarray(hdr[:, 0:8]).view('<u8').reshape(-1)
            log = np.ascontiguousarray(hdr[:, 14:22]).view('<u8').reshape(-1)
            pub = np.ascontiguousarray(hdr[:, 22:30]).view('<u8').reshape(-1)
            groups.append((buf, offs + _MSG_HDR_LEN, length.astype(np.int64) - 22))
            log_parts.append(log.astype(np.int64))
            pub_parts.append(pub.astype(np.int64))
    if not log_parts:
        return [], np.zeros(0, np.int64), np.zeros(0, np.int64)
    return groups, np.concatenate(log_parts), np.concatenate(pub_parts)


def _order(log: I64Array) -> npt.NDArray[np.intp] | None:
    """The permutation into log-time order (stable), ``None`` if already in order."""
    if len(log) < 2 or bool((np.diff(log) >= 0).all()):
        return None
    return np.argsort(log, kind='stable')


def joint_state_series(channels: list[tuple[McapFile, ChannelRecord]],
                       topic: str) -> JointStateSeries:
    """A JointState topic as columns, in log-time order.

    :raises ColumnarLayoutError: if its joints or sizes change.
    """
    groups, log, pub = gather(channels)
    cols = decode_columns(groups, kind='joint_state', topic=topic)
    pos, vel, eff = cols.arrays
    stamp = cols.stamp_ns
    order = _order(log)
    if order is not None:
        log, pub, stamp = log[order], pub[order], stamp[order]
        pos, vel, eff = pos[order], vel[order], eff[order]
    return JointStateSeries(t_ns=log, names=cols.strings[1:], position=pos, velocity=vel,
                            effort=eff, stamp_ns=stamp, publish_time_ns=pub)


def float64_array_series(channels: list[tuple[McapFile, ChannelRecord]],
                         topic: str) -> Float64ArraySeries:
    """A Float64MultiArray topic as columns, in log-time order.

    :raises ColumnarLayoutError: if its size changes.
    """
    groups, log, pub = gather(channels)
    cols = decode_columns(groups, kind='float64_array', topic=topic)
    (data,) = cols.arrays
    order = _order(log)
    if order is not None:
        log, pub, data = log[order], pub[order], data[order]
    return Float64ArraySeries(t_ns=log, data=data, labels=cols.strings, publish_time_ns=pub)
