"""Columnar CDR decoding of ``sensor_msgs/JointState`` and ``std_msgs/Float64MultiArray``.

XCDR1 little endian (encapsulation ``00 01 00 00``), alignment counted from the byte after
the 4-byte encapsulation header: 4 for lengths, 8 for float64 elements (only when the
sequence is not empty).

The fast path works on a whole topic at once: every message whose *structural* bytes (all
but the stamp and the float payload) equal those of the first message has the same layout,
so its floats sit at the same offsets and one numpy gather reads them all. Messages that
differ (other joint names, sizes) are decoded one by one; a topic whose names or sizes
really change is refused, since it has no columnar form.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ColumnarLayoutError

U8Array = npt.NDArray[np.uint8]
F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]

_U32 = struct.Struct('<I')
_I32U32 = struct.Struct('<iI')
_CDR_LE = (b'\x00\x01', b'\x00\x03')  # CDR_LE, PL_CDR_LE (same layout for these types)


@dataclass(frozen=True)
class Layout:
    """Where a message's variable parts are (offsets relative to the message start).

    :param length: total message size, bytes (encapsulation header included).
    :param arrays: (offset, count) of each float64 array, in field order.
    :param strings: the string fields decoded (frame_id, names / dim labels).
    :param stamp: True if bytes 4..12 are a stamp (varying, not structural).
    :param free: (offset, length) of string contents that vary per message without changing
        the layout: ``frame_id``, the dimension labels (the rig's authentication tags, of
        fixed length, live there: nodes/auth.py).
    :param n_free: how many leading ``strings`` those are.
    """

    length: int
    arrays: tuple[tuple[int, int], ...]
    strings: tuple[str, ...]
    stamp: bool
    free: tuple[tuple[int, int], ...] = ()
    n_free: int = 0


class _BadCdrError(Exception):
    pass


def _align(pos: int, n: int) -> int:
    # pos counts from the message start; CDR alignment counts from byte 4.
    r = (pos - 4) % n
    return pos if r == 0 else pos + n - r


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if n == 0 or pos + n > len(buf):
        raise _BadCdrError
    text = buf[pos:pos + n - 1].decode('utf-8', errors='replace')
    return text, pos + n


def _f64_seq(buf: bytes, pos: int) -> tuple[int, int, int]:
    """-> (data offset, count, next position)."""
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if n:
        pos = _align(pos, 8)
    end = pos + 8 * n
    if end > len(buf):
        raise _BadCdrError
    return pos, n, end


def _check_header(buf: bytes) -> None:
    if len(buf) < 4 or buf[:2] not in _CDR_LE:
        raise _BadCdrError


def joint_state_layout(buf: bytes) -> Layout:
    """Parse one JointState message's layout; raises ``_BadCdrError`` if it is not one."""
    try:
        _check_header(buf)
        pos = 12  # after the header stamp
        frame_id, pos = _string(buf, pos)
        free = ((16, pos - 17),)  # the content, without length and NUL
        pos = _align(pos, 4)
        (n_names,) = _U32.unpack_from(buf, pos)
        pos += 4
        if n_names > len(buf):
            raise _BadCdrError
        names = []
        for _ in range(n_names):
            name, pos = _string(buf, pos)
            names.append(name)
        arrays = []
        for _ in range(3):
            off, n, pos = _f64_seq(buf, pos)
            arrays.append((off, n))
    except struct.error:
        raise _BadCdrError from None
    if pos != len(buf):
        raise _BadCdrError
    return Layout(len(buf), tuple(arrays), (frame_id, *names), True, free, 1)


def float64_array_layout(buf: bytes) -> Layout:
    """Parse one Float64MultiArray message's layout; raises ``_BadCdrError`` if it is not one."""
    try:
        _check_header(buf)
        pos = 4
        (n_dims,) = _U32.unpack_from(buf, pos)
        pos += 4
        if n_dims > len(buf):
            raise _BadCdrError
        labels = []
        free = []
        for _ in range(n_dims):
            start = _align(pos, 4) + 4
            label, pos = _string(buf, pos)
            labels.append(label)
            free.append((start, pos - start - 1))
            pos = _align(pos, 4) + 8  # size, stride
        pos = _align(pos, 4) + 4  # data_offset
        off, n, pos = _f64_seq(buf, pos)
    except struct.error:
        raise _BadCdrError from None
    if pos > len(buf):
        raise _BadCdrError
    return Layout(len(buf), ((off, n),), tuple(labels), False, tuple(free), len(labels))


def _gather(mat_src: U8Array, starts: I64Array, length: int) -> U8Array:
    """(N, length) matrix of the bytes ``src[starts[i] : starts[i] + length]``."""
    idx = starts[:, None] + np.arange(length, dtype=np.int64)[None, :]
    return mat_src[idx]


@dataclass(frozen=True)
class Columns:
    """Decoded columns of one topic.

    :param arrays: one (N, n_k) float64 array per float field.
    :param strings: the strings shared by every message (frame_id + names, or labels).
    :param stamp_ns: (N,) header stamps, ns (zeros when the type has none).
    """

    arrays: tuple[F64Array, ...]
    strings: tuple[str, ...]
    stamp_ns: I64Array


def decode_columns(
    buffers: list[tuple[U8Array, I64Array, I64Array]], *, kind: str, topic: str,
) -> Columns:
    """Decode messages given as (chunk bytes, data starts, data lengths) groups.

    :param kind: ``joint_state`` or ``float64_array``.
    :raises ColumnarLayoutError: if the messages are not of that type or change layout.
    """
    parse = joint_state_layout if kind == 'joint_state' else float64_array_layout
    total = sum(len(s) for _b, s, _l in buffers)
    n_arrays = 3 if kind == 'joint_state' else 1
    if total == 0:
        empty = tuple(np.zeros((0, 0)) for _ in range(n_arrays))
        return Columns(empty, (), np.zeros(0, dtype=np.int64))
    first_buf, first_starts, first_lens = next((b, s, n) for b, s, n in buffers if len(s))
    s0, n0 = int(first_starts[0]), int(first_lens[0])
    ref_bytes = first_buf[s0:s0 + n0].tobytes()
    try:
        ref = parse(ref_bytes)
    except _BadCdrError:
        msg = f'topic {topic}: first message is not a valid {kind.replace("_", " ")} (CDR)'
        raise ColumnarLayoutError(msg) from None
    structural = np.ones(ref.length, dtype=bool)
    if ref.stamp:
        structural[4:12] = False
    for off, n in ref.arrays:
        structural[off:off + 8 * n] = False
    for off, n in ref.free:
        structural[off:off + n] = False
    ref_struct = np.frombuffer(ref_bytes, dtype=np.uint8)[structural]
    outs = [np.empty((total, n), dtype=np.float64) for _off, n in ref.arrays]
    stamps = np.zeros(total, dtype=np.int64)
    row = 0
    for buf, starts, lens in buffers:
        k = len(starts)
        if k == 0:
            continue
        same_len = lens == ref.length
        good = np.zeros(k, dtype=bool)
        if same_len.any():
            sel = np.nonzero(same_len)[0]
            mat = _gather(buf, starts[sel], ref.length)
            ok = (mat[:, structural] == ref_struct[None, :]).all(axis=1)
            good[sel[ok]] = True
            rows_ok = row + sel[ok]
            mat_ok = mat[ok]
            for out, (off, n) in zip(outs, ref.arrays):
                if n:
                    out[rows_ok] = np.ascontiguousarray(mat_ok[:, off:off + 8 * n]).view(
                        '<f8').reshape(-1, n)
            if ref.stamp:
                st = np.ascontiguousarray(mat_ok[:, 4:12])
                sec = st[:, 0:4].copy().view('<i4').reshape(-1).astype(np.int64)
                nsec = st[:, 4:8].copy().view('<u4').reshape(-1).astype(np.int64)
                stamps[rows_ok] = sec * 1_000_000_000 + nsec
        for i in np.nonzero(~good)[0]:
            s, n = int(starts[i]), int(lens[i])
            one = buf[s:s + n].tobytes()
            try:
                lay = parse(one)
            except _BadCdrError:
                msg = f'topic {topic}: message {row + i} is not a valid {kind.replace("_", " ")}'
                raise ColumnarLayoutError(msg) from None
            if lay.strings[lay.n_free:] != ref.strings[ref.n_free:] or \
                    [c for _o, c in lay.arrays] != [c for _o, c in ref.arrays]:
                what = 'joint names or array sizes' if ref.stamp else 'dimensions or data size'
                msg = (f'topic {topic}: {what} change at message {row + i} '
                       f'({list(lay.strings[lay.n_free:])}, sizes {[c for _o, c in lay.arrays]}'
                       f' vs {list(ref.strings[ref.n_free:])}, sizes '
                       f'{[c for _o, c in ref.arrays]}); read it with messages() instead')
                raise ColumnarLayoutError(msg)
            for out, (off, cnt) in zip(outs, lay.arrays):
                if cnt:
                    out[row + i] = np.frombuffer(one, dtype='<f8', count=cnt, offset=off)
            if ref.stamp:
                sec, nsec = _I32U32.unpack_from(one, 4)
                stamps[row + i] = sec * 1_000_000_000 + nsec
        row += k
    return Columns(tuple(outs), ref.strings, stamps)
