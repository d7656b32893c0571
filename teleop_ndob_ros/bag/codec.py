"""ROS 2 CDR for the rig's message types: the one module that reads or writes their bytes.

Three access patterns of one format. Longer than 400 lines because they share the layouts and
the alignment rules of one format, which is the one thing this module keeps in one place:

* **per message**, for the nodes' raw (serialized) subscriptions: :func:`parse_joint_state`,
  :func:`parse_float64_multiarray`, :func:`clock_ns_from_cdr` give the fields as read-only
  numpy views of the bytes;
* **columnar**, for the analysis: :func:`decode_columns` reads a whole topic at once;
* **encoding**, for ``simulate --record``: :class:`MessageFactory` (rosbags' Jazzy typestore,
  one message at a time, the reference) and :class:`CdrTemplate` (every sample of one layout
  at once, byte-identical to rosbags: a test checks every message).

The hand-written paths stay because rosbags cannot do their job at the speed needed, measured
with ``python -m teleop_ndob_ros.bag.bench --codec`` (both figures in the same run, 20k
messages, 2-core dev machine under load):

* :func:`parse_joint_state` 1.6-1.7x the rosbags path that does the same job
  (:func:`.bench.rosbags_parse_joint_state`: the typestore's generated deserializer plus
  the same bounds and stamp checks; 26 vs 43 us per message).
  rosbags' public ``Typestore.deserialize_cdr`` cannot be used at all on a raw
  subscription: it refuses a message followed by more than 3 bytes, and rmw_fastrtps hands
  over exactly that (an empty JointState arrives as 44 bytes, 36 of them the message);
* :func:`decode_columns` 5-17x rosbags deserializing every message into numpy rows;
* :class:`CdrTemplate` 60-200x rosbags' ``serialize_cdr`` per message;
* :func:`clock_ns_from_cdr` 5-6x ``deserialize_cdr`` of a ``Clock``.

Diagnostics and every type without a columnar form go through rosbags.

The wire format: XCDR1 (encapsulation ``00 01 00 00`` little endian, ``00 00`` big endian),
alignment counted from the byte after the 4-byte encapsulation header; a sequence is a uint32
count and its elements, float64 elements aligned to 8 only when the sequence is not empty;
a string's length counts its terminating NUL.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import BadInputError, ColumnarLayoutError

U8Array = npt.NDArray[np.uint8]
F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]

_NS = 1_000_000_000
#: The longest sequence a per-message parse accepts (joints, labels, floats).
MAX_SEQ = 4096
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK = 'rosgraph_msgs/msg/Clock'


# --- per message --------------------------------------------------------------------------

class RawJointState:
    """The fields of a serialized ``sensor_msgs/JointState`` that the nodes use; arrays are
    read-only float64 views of the message bytes (the reader copies them)."""

    __slots__ = ('effort', 'frame_id', 'name', 'position', 'stamp_ns', 'velocity')

    def __init__(self) -> None:
        self.stamp_ns = 0
        self.frame_id = ''
        self.name: list[str] = []
        self.position: F64Array = np.empty(0)
        self.velocity: F64Array = np.empty(0)
        self.effort: F64Array = np.empty(0)


_LE = (struct.Struct('<I'), struct.Struct('<iI'), np.dtype('<f8'))
_BE = (struct.Struct('>I'), struct.Struct('>iI'), np.dtype('>f8'))


def _malformed(what: str, data: Any) -> BadInputError:
    return BadInputError('cdr', 'malformed',
                         f'cdr: expected a serialized {what}, got {len(data)} bytes that do not '
                         f'parse as one')


class _Cursor:
    """Reads one message; raises ``IndexError`` past its end."""

    __slots__ = ('data', 'end', 'f64', 'i32u32', 'o', 'u32')

    def __init__(self, data: Any, what: str, kinds: tuple[int, ...] = (0, 1)) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in kinds:
            raise _malformed(what, data)
        self.u32, self.i32u32, self.f64 = _LE if data[1] & 1 else _BE
        self.data = data
        self.o = 0  # offset within the body, which starts at byte 4
        self.end = len(data) - 4

    def align(self, a: int) -> None:
        self.o += -self.o % a

    def uint32(self) -> int:
        self.align(4)
        if self.o + 4 > self.end:
            raise IndexError
        (v,) = self.u32.unpack_from(self.data, 4 + self.o)
        self.o += 4
        return int(v)

    def count(self) -> int:
        c = self.uint32()
        if c > MAX_SEQ:
            raise IndexError
        return c

    def string_at(self) -> tuple[int, int]:
        """-> (offset in the message, length without NUL) of the next string."""
        size = self.uint32()
        if size > self.end - self.o:
            raise IndexError
        start = 4 + self.o
        self.o += size
        return start, max(size - 1, 0)

    def string(self) -> str:
        start, n = self.string_at()
        return bytes(self.data[start:start + n]).decode('utf-8')

    def doubles_at(self) -> tuple[int, int]:
        """-> (offset in the message, count) of the next float64 sequence."""
        c = self.count()
        if c == 0:
            return 4 + self.o, 0
        self.align(8)
        if self.o + 8 * c > self.end:
            raise IndexError
        start = 4 + self.o
        self.o += 8 * c
        return start, c

    def doubles(self) -> F64Array:
        start, c = self.doubles_at()
        if c == 0:
            return np.empty(0)
        a = np.frombuffer(self.data, dtype=self.f64, count=c, offset=start)
        return a if self.f64.isnative else a.astype(np.float64)


def _checked_stamp(sec: int, nsec: int, field: str) -> int:
    if sec < 0 or nsec >= _NS:
        raise BadInputError(field, 'bad_stamp',
                            f'{field}: expected sec >= 0 and nanosec < 1e9, got '
                            f'sec={sec} nanosec={nsec}')
    return sec * _NS + nsec


def clock_ns_from_cdr(data: bytes) -> int:
    """The stamp of a serialized ``rosgraph_msgs/Clock`` (int32 sec, uint32 nanosec after the
    encapsulation header), so ``/clock`` needs no Python message object.

    :raises BadInputError: (``bad_stamp``) if the buffer is too short or the stamp invalid.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise BadInputError('clock', 'bad_stamp',
                            f'clock: expected a CDR-encoded rosgraph_msgs/Clock, got '
                            f'{len(data)} bytes {bytes(data[:12])!r}')
    sec, nsec = (_LE if data[1] == 1 else _BE)[1].unpack_from(data, 4)
    if sec < 0 or nsec >= _NS:
        return _checked_stamp(sec, nsec, 'clock')  # raises
    return sec * _NS + nsec


def leading_stamp_ns(data: bytes) -> int:
    """The ``builtin_interfaces/Time`` a message starts with (``header.stamp``, a ``Clock``),
    ns, without checks: the recorder's view of any stamped type; -1 if it is too short."""
    if len(data) < 12:
        return -1
    sec, nsec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return int(sec) * _NS + int(nsec)


class _Shape:
    """The structure of one message layout, learnt from a full parse: the messages of a
    stream share it (same joints, sizes and tag lengths) and differ only in the stamp, the
    free strings (``frame_id``, labels: the rig's tags) and the float payload.

    A message whose length and every structural byte (everything but those, the padding
    and the trailing bytes) equal this one's parses to the same offsets, so it is read
    without the cursor. ``fixed`` are the structural slices, ``free`` the ``(start, size)``
    of each free string, ``arrays`` the ``(start, count)`` of each float64 sequence;
    ``stamp``: bytes 4..12 are a stamp (varying), not structure.
    """

    __slots__ = ('arrays', 'end', 'expected', 'f64', 'fixed', 'free', 'span', 'strings')

    def __init__(self, data: Any, free: Sequence[tuple[int, int]],
                 arrays: Sequence[tuple[int, int]], end: int, strings: list[str],
                 f64: np.dtype[Any], *, stamp: bool) -> None:
        cuts = sorted([*([(4, 12)] if stamp else []), *((s, s + n) for s, n in free),
                       *((s, s + 8 * c) for s, c in arrays)])
        fixed, at = [], 0
        for a, b in cuts:
            if a > at:
                fixed.append(slice(at, a))
            at = max(at, b)
        if end > at:
            fixed.append(slice(at, end))
        self.fixed = operator.itemgetter(*fixed, slice(0, 0))  # always a tuple
        self.expected = self.fixed(bytes(data))
        self.free = tuple(free)
        self.arrays = tuple(arrays)
        self.end = end  # where the message ends (trailing bytes after it are not its own)
        self.strings = strings
        self.f64 = f64
        # one float64 view over all the sequences, when their starts share the alignment
        # (JointState: 8 bytes of count and padding between them), sliced per sequence
        full = [(s, c) for s, c in arrays if c]
        self.span: tuple[int, int, tuple[slice | None, ...]] | None = None
        if full and all((s - full[0][0]) % 8 == 0 for s, _ in full):
            first = full[0][0]
            last = full[-1][0] + 8 * full[-1][1]
            self.span = (first, (last - first) // 8,
                         tuple(slice((s - first) // 8, (s - first) // 8 + c) if c else None
                               for s, c in arrays))


_new_raw = object.__new__  # every slot is set below: no __init__ defaults to build
#: learnt shapes by message length, per type; bounded (a stream of ever new shapes, an
#: outsider's, falls back to the full parse and is not cached beyond this).
_SHAPES_MAX = 64
_js_shapes: dict[int, _Shape] = {}
_fm_shapes: dict[int, _Shape] = {}


def _learn(cache: dict[int, _Shape], data: Any, shape: _Shape) -> None:
    if len(cache) >= _SHAPES_MAX:
        cache.clear()
    cache[len(data)] = shape


def _views(data: Any, shape: _Shape) -> list[F64Array]:
    f64 = shape.f64
    if shape.span is not None:
        first, count, cuts = shape.span
        whole = np.frombuffer(data, dtype=f64, count=count, offset=first)
        out = [np.empty(0) if c is None else whole[c] for c in cuts]
    else:
        out = [np.frombuffer(data, dtype=f64, count=c, offset=s) if c else np.empty(0)
               for s, c in shape.arrays]
    return out if f64.isnative else [a.astype(np.float64) for a in out]


def parse_joint_state(data: Any) -> RawJointState:
    """A serialized ``sensor_msgs/JointState`` (bytes from a ``raw=True`` subscription).

    A message of a layout seen before (:class:`_Shape`) is read at its known offsets; any
    other goes through the cursor, which checks every bound.

    :raises BadInputError: (``malformed``) if the bytes do not parse; (``bad_stamp``) for a
        negative second or a nanosecond field >= 1e9.
    """
    shape = _js_shapes.get(len(data))
    if shape is not None and shape.fixed(data) == shape.expected:
        out = _new_raw(RawJointState)
        (fs, fn), = shape.free
        try:
            out.frame_id = bytes(data[fs:fs + fn]).decode('utf-8')
        except UnicodeDecodeError:
            raise _malformed('sensor_msgs/JointState', data) from None
        out.name = list(shape.strings)
        out.position, out.velocity, out.effort = _views(data, shape)
        cur_s = _LE[1] if data[1] & 1 else _BE[1]
        sec, nsec = cur_s.unpack_from(data, 4)
        out.stamp_ns = _checked_stamp(sec, nsec, 'header.stamp')
        return out
    return _parse_joint_state_full(data)[0]


def _parse_joint_state_full(data: Any, cursor: Callable[[Any, str], _Cursor] = _Cursor
                            ) -> tuple[RawJointState, _Shape]:
    cur = cursor(data, 'sensor_msgs/JointState')
    out = RawJointState()
    try:
        if cur.end < 8:
            raise IndexError
        sec, nsec = cur.i32u32.unpack_from(data, 4)
        cur.o = 8
        frame = cur.string_at()
        out.frame_id = bytes(data[frame[0]:frame[0] + frame[1]]).decode('utf-8')
        out.name = [cur.string() for _ in range(cur.count())]
        arrays = [cur.doubles_at() for _ in range(3)]
    except (IndexError, UnicodeDecodeError, struct.error, ValueError):
        raise _malformed('sensor_msgs/JointState', data) from None
    out.stamp_ns = _checked_stamp(sec, nsec, 'header.stamp')
    shape = _Shape(data, (frame,), arrays, 4 + cur.o, list(out.name), cur.f64, stamp=True)
    out.position, out.velocity, out.effort = _views(data, shape)
    _learn(_js_shapes, data, shape)
    return out, shape


def parse_float64_multiarray(data: Any) -> tuple[list[str], F64Array]:
    """The ``layout.dim`` labels and the ``data`` of a serialized
    ``std_msgs/Float64MultiArray`` (``data`` as a read-only float64 view). The rig's own
    messages carry their tag in the first label (``nodes/auth.py``). A layout seen before is
    read at its known offsets (:class:`_Shape`).

    :raises BadInputError: (``malformed``) if the bytes do not parse.
    """
    shape = _fm_shapes.get(len(data))
    if shape is not None and shape.fixed(data) == shape.expected:
        try:
            labels = [bytes(data[s:s + n]).decode('utf-8') for s, n in shape.free]
        except UnicodeDecodeError:
            raise _malformed('std_msgs/Float64MultiArray', data) from None
        return labels, _views(data, shape)[0]
    labels, shape = _parse_float64_multiarray_full(data)
    return labels, _views(data, shape)[0]


def _parse_float64_multiarray_full(data: Any,
                                   cursor: Callable[[Any, str], _Cursor] = _Cursor
                                   ) -> tuple[list[str], _Shape]:
    cur = cursor(data, 'std_msgs/Float64MultiArray')
    try:
        labels, free = [], []
        for _ in range(cur.count()):  # layout.dim: label, size, stride
            span = cur.string_at()
            labels.append(bytes(data[span[0]:span[0] + span[1]]).decode('utf-8'))
            free.append(span)
            cur.uint32()
            cur.uint32()
        cur.uint32()  # layout.data_offset
        array = cur.doubles_at()
    except (IndexError, UnicodeDecodeError, struct.error, ValueError):
        raise _malformed('std_msgs/Float64MultiArray', data) from None
    shape = _Shape(data, free, (array,), 4 + cur.o, [], cur.f64, stamp=False)
    _learn(_fm_shapes, data, shape)
    return labels, shape


class _PadCursor(_Cursor):
    """A cursor that notes where the alignment padding is (``(start, size)``)."""

    __slots__ = ('pads',)

    def __init__(self, data: Any, what: str, kinds: tuple[int, ...] = (0, 1)) -> None:
        super().__init__(data, what, kinds)
        self.pads: list[tuple[int, int]] = []

    def align(self, a: int) -> None:
        pad = -self.o % a
        if pad:
            self.pads.append((4 + self.o, pad))
        self.o += pad


def padding_spans(data: Any, kind: str) -> list[tuple[int, int]]:
    """The alignment padding of a serialized ``JointState`` or ``Float64MultiArray``
    (``(start, size)``, see :func:`variable_spans`): rclpy's ``serialize_message`` leaves
    it uninitialised, a publish sends zeros."""
    full = _parse_joint_state_full if kind == 'joint_state' else _parse_float64_multiarray_full
    made: list[_PadCursor] = []

    def cursor(d: Any, what: str) -> _PadCursor:
        made.append(_PadCursor(d, what))
        return made[-1]

    full(data, cursor)
    return made[0].pads


def variable_spans(data: Any, kind: str
                   ) -> tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...], int]:
    """Where a serialized ``JointState`` (``kind='joint_state'``) or ``Float64MultiArray``
    (``'float64_array'``) varies from one message of its layout to the next: the free
    strings (``(start, bytes)``: frame id, dim labels) and the float64 sequences (``(start,
    count)``), offsets from the message start; and where the message ends (rclpy's
    ``serialize_message`` may leave bytes after it). For writing messages from a template.

    :raises BadInputError: (``malformed``) if the bytes do not parse.
    """
    full = _parse_joint_state_full if kind == 'joint_state' else _parse_float64_multiarray_full
    shape = full(data)[1]
    return shape.free, shape.arrays, shape.end


def parse_float64_array(data: Any) -> F64Array:
    """The ``data`` of a serialized ``std_msgs/Float64MultiArray`` (layout skipped), as a
    read-only float64 view.

    :raises BadInputError: (``malformed``) if the bytes do not parse.
    """
    return parse_float64_multiarray(data)[1]


# --- columnar -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Layout:
    """Where a message's variable parts are (offsets relative to the message start).

    :param length: total message size, bytes (encapsulation header included).
    :param arrays: (offset, count) of each float64 array, in field order.
    :param strings: the string fields decoded (frame_id, names / dim labels).
    :param stamp: True if bytes 4..12 are a stamp (varying, not structural).
    :param free: (offset, length) of string contents that vary per message without changing
        the layout: ``frame_id``, the dimension labels (the rig's authentication tags, of
        fixed length, live there: ``nodes/auth.py``).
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


# The columnar path reads little-endian CDR_LE and PL_CDR_LE (same layout for these types).
_COLUMNAR_KINDS = (1, 3)


def _text(buf: bytes, span: tuple[int, int]) -> str:
    return buf[span[0]:span[0] + span[1]].decode('utf-8', errors='replace')


def joint_state_layout(buf: bytes) -> Layout:
    """One JointState message's layout; raises ``_BadCdrError`` if it is not one."""
    try:
        cur = _Cursor(buf, JOINT_STATE, _COLUMNAR_KINDS)
        cur.o = 8  # after the header stamp
        frame = cur.string_at()
        names = [_text(buf, cur.string_at()) for _ in range(cur.count())]
        arrays = tuple(cur.doubles_at() for _ in range(3))
    except (BadInputError, IndexError, struct.error):
        raise _BadCdrError from None
    if 4 + cur.o != len(buf):
        raise _BadCdrError
    return Layout(len(buf), arrays, (_text(buf, frame), *names), True, (frame,), 1)


def float64_array_layout(buf: bytes) -> Layout:
    """One Float64MultiArray message's layout; raises ``_BadCdrError`` if it is not one."""
    try:
        cur = _Cursor(buf, FLOAT64_ARRAY, _COLUMNAR_KINDS)
        free = []
        for _ in range(cur.count()):
            free.append(cur.string_at())
            cur.uint32()  # size
            cur.uint32()  # stride
        cur.uint32()  # data_offset
        arrays = (cur.doubles_at(),)
    except (BadInputError, IndexError, struct.error):
        raise _BadCdrError from None
    labels = tuple(_text(buf, f) for f in free)
    return Layout(len(buf), arrays, labels, False, tuple(free), len(labels))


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


def byte_rows(buf: Any, starts: I64Array, width: int, first: int = 0) -> U8Array:
    """``(N, width)`` copy of the bytes ``buf[s + first : s + first + width]`` for each
    ``s`` of ``starts``: one row copy each through a strided view (no ``N x width`` index
    matrix; a start past the end raises IndexError as a plain index would)."""
    size = len(buf)  # bytes, mmap or a 1-D uint8 array
    if len(starts) == 0:
        return np.zeros((0, width), dtype=np.uint8)
    if width <= 0 or size < first + width:
        raise IndexError(f'rows of {width} bytes at offset {first} past a buffer of '
                         f'{size} bytes')
    windows = np.ndarray((size - first - width + 1, width), dtype=np.uint8, buffer=buf,
                         offset=first, strides=(1, 1))
    return np.asarray(windows[starts])


def _stamps(mat: U8Array) -> I64Array:
    st = np.ascontiguousarray(mat[:, 4:12])
    sec = st[:, 0:4].copy().view('<i4').reshape(-1).astype(np.int64)
    nsec = st[:, 4:8].copy().view('<u4').reshape(-1).astype(np.int64)
    return sec * _NS + nsec


def decode_columns(
    buffers: list[tuple[U8Array, I64Array, I64Array]], *, kind: str, topic: str,
) -> Columns:
    """Decode messages given as (chunk bytes, data starts, data lengths) groups.

    Every message whose *structural* bytes (all but the stamp, the free strings and the float
    payload) equal those of the first message has its layout, so one numpy gather reads them
    all; the others are parsed one by one, and a topic whose names or sizes really change is
    refused (it has no columnar form).

    :param kind: ``joint_state`` or ``float64_array``.
    :raises ColumnarLayoutError: if the messages are not of that type or change layout.
    """
    parse = joint_state_layout if kind == 'joint_state' else float64_array_layout
    total = sum(len(s) for _b, s, _l in buffers)
    if total == 0:
        empty = tuple(np.zeros((0, 0)) for _ in range(3 if kind == 'joint_state' else 1))
        return Columns(empty, (), np.zeros(0, dtype=np.int64))
    first_buf, first_starts, first_lens = next((b, s, n) for b, s, n in buffers if len(s))
    s0, n0 = int(first_starts[0]), int(first_lens[0])
    ref_bytes = first_buf[s0:s0 + n0].tobytes()
    what = kind.replace('_', ' ')
    try:
        ref = parse(ref_bytes)
    except _BadCdrError:
        msg = f'topic {topic}: first message is not a valid {what} (CDR)'
        raise ColumnarLayoutError(msg) from None
    structural = np.ones(ref.length, dtype=bool)
    if ref.stamp:
        structural[4:12] = False
    for off, n in (*((o, 8 * c) for o, c in ref.arrays), *ref.free):
        structural[off:off + n] = False
    ref_struct = np.frombuffer(ref_bytes, dtype=np.uint8)[structural]
    outs = [np.empty((total, n), dtype=np.float64) for _off, n in ref.arrays]
    stamps = np.zeros(total, dtype=np.int64)
    row = 0
    for buf, starts, lens in buffers:
        good = np.zeros(len(starts), dtype=bool)
        sel = np.nonzero(lens == ref.length)[0]
        if len(sel):
            mat = byte_rows(buf, starts[sel], ref.length)
            ok = (mat[:, structural] == ref_struct[None, :]).all(axis=1)
            good[sel[ok]] = True
            rows_ok, mat_ok = row + sel[ok], mat[ok]
            for out, (off, n) in zip(outs, ref.arrays):
                if n:
                    out[rows_ok] = np.ascontiguousarray(mat_ok[:, off:off + 8 * n]).view(
                        '<f8').reshape(-1, n)
            if ref.stamp:
                stamps[rows_ok] = _stamps(mat_ok)
        for i in np.nonzero(~good)[0]:
            s, n = int(starts[i]), int(lens[i])
            one = buf[s:s + n].tobytes()
            try:
                lay = parse(one)
            except _BadCdrError:
                msg = f'topic {topic}: message {row + i} is not a valid {what}'
                raise ColumnarLayoutError(msg) from None
            sizes, ref_sizes = [c for _o, c in lay.arrays], [c for _o, c in ref.arrays]
            if lay.strings[lay.n_free:] != ref.strings[ref.n_free:] or sizes != ref_sizes:
                change = 'joint names or array sizes' if ref.stamp else 'dimensions or data size'
                msg = (f'topic {topic}: {change} change at message {row + i} '
                       f'({list(lay.strings[lay.n_free:])}, sizes {sizes} vs '
                       f'{list(ref.strings[ref.n_free:])}, sizes {ref_sizes}); read it with '
                       'messages() instead')
                raise ColumnarLayoutError(msg)
            for out, (off, cnt) in zip(outs, lay.arrays):
                if cnt:
                    out[row + i] = np.frombuffer(one, dtype='<f8', count=cnt, offset=off)
            if ref.stamp:
                stamps[row + i] = _stamps(np.frombuffer(one, dtype=np.uint8)[None, :])[0]
        row += len(starts)
    return Columns(tuple(outs), ref.strings, stamps)


# --- encoding -----------------------------------------------------------------------------

_TYPESTORE: Any = None


def jazzy_typestore() -> Any:
    """rosbags' Jazzy typestore, one per process, built on first use (it takes ~0.1 s)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class MessageFactory:
    """One message at a time, serialized by rosbags' Jazzy typestore."""

    def __init__(self) -> None:
        self.ts = jazzy_typestore()
        t = self.ts.types
        self.Time = t['builtin_interfaces/msg/Time']
        self.Header = t['std_msgs/msg/Header']
        self.JointState = t[JOINT_STATE]
        self.Float64MultiArray = t[FLOAT64_ARRAY]
        self.Layout = t['std_msgs/msg/MultiArrayLayout']
        self.Clock = t[CLOCK]
        self.DiagnosticArray = t['diagnostic_msgs/msg/DiagnosticArray']
        self.DiagnosticStatus = t['diagnostic_msgs/msg/DiagnosticStatus']
        self.KeyValue = t['diagnostic_msgs/msg/KeyValue']
        self._empty = np.zeros(0)

    def cdr(self, msg: Any) -> bytes:
        """``msg`` (a rosbags message object) as CDR bytes."""
        return bytes(self.ts.serialize_cdr(msg, msg.__msgtype__))

    def time(self, ns: int) -> Any:
        """A ``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
        return self.Time(sec=ns // _NS, nanosec=ns % _NS)

    def joint_state(self, ns: int, names: list[str], position: F64Array | None,
                    velocity: F64Array | None, effort: F64Array | None) -> bytes:
        """A JointState stamped ``ns``; a ``None`` field is empty."""
        e = self._empty
        return self.cdr(self.JointState(
            header=self.Header(stamp=self.time(ns), frame_id=''), name=names,
            position=e if position is None else position,
            velocity=e if velocity is None else velocity,
            effort=e if effort is None else effort))

    def float64_array(self, data: F64Array) -> bytes:
        """A Float64MultiArray with an empty layout (what a ros2_control
        JointGroupEffortController expects)."""
        return self.cdr(self.Float64MultiArray(layout=self.Layout(dim=[], data_offset=0),
                                               data=data))

    def clock(self, ns: int) -> bytes:
        """A ``rosgraph_msgs/Clock`` of ``ns``."""
        return self.cdr(self.Clock(clock=self.time(ns)))

    def diagnostics(self, ns: int, k: int, t_s: float) -> bytes:
        """The offline run's one-status DiagnosticArray for sample ``k``."""
        status = self.DiagnosticStatus(
            level=0, name='teleop_ndob_ros/simulate', message='offline run: no timing',
            hardware_id='', values=[self.KeyValue(key='sample', value=str(k)),
                                    self.KeyValue(key='sim_time_s', value=repr(t_s))])
        return self.cdr(self.DiagnosticArray(
            header=self.Header(stamp=self.time(ns), frame_id=''), status=[status]))


_MARK_SEC, _MARK_NSEC = 0x2468ACE1, 0x13579BDF
_STAMP = struct.Struct('<iI')


def _marker(i: int, j: int) -> float:
    # Tiny, distinct values whose 8 bytes appear nowhere else in a message.
    return float(np.float64(7.77e-300) * (1 + 64 * i + j))


class CdrTemplate:
    """Serialize many messages of one fixed layout at once.

    rosbags serializes one message whose floats (and stamp) are marker values; the marker
    bytes locate the stamp and each float64 array in the CDR, and every sample's values are
    written there with numpy. The other bytes (names, lengths, padding) are the same for
    every sample, so each result equals rosbags' own serialization of that sample.

    :param build: ``build(ns, arrays)`` -> CDR bytes of one message via :class:`MessageFactory`.
    :param sizes: the length of each float64 array.
    :param stamp: whether the message starts with a ``builtin_interfaces/Time`` stamp.
    """

    def __init__(self, build: Any, sizes: Sequence[int], *, stamp: bool) -> None:
        marks = [np.array([_marker(i, j) for j in range(n)]) for i, n in enumerate(sizes)]
        self.template: bytes = build(_MARK_SEC * _NS + _MARK_NSEC, marks)
        self.stamp_offset: int | None = None
        if stamp:
            self.stamp_offset = self._find(_STAMP.pack(_MARK_SEC, _MARK_NSEC))
        self.arrays: list[tuple[int, int]] = [
            (self._find(m.astype('<f8').tobytes()), len(m)) if len(m) else (-1, 0)
            for m in marks]

    def _find(self, needle: bytes) -> int:
        off = self.template.find(needle)
        if off < 0 or self.template.find(needle, off + 1) >= 0:
            raise RuntimeError('CDR template: a marker is missing or not unique')
        return off

    def rows(self, stamps_ns: I64Array | None, arrays: Sequence[F64Array]) -> list[bytes]:
        """One CDR message per row: ``stamps_ns`` (N,) int ns, ``arrays`` (N, size) each."""
        buf = self.buffer(stamps_ns, arrays)
        flat, length = buf.tobytes(), buf.shape[1]
        return [flat[i * length:(i + 1) * length] for i in range(len(buf))]

    def buffer(self, stamps_ns: I64Array | None, arrays: Sequence[F64Array]) -> U8Array:
        """The messages of :meth:`rows` as one ``(N, len(template))`` uint8 array, row ``k``
        the CDR bytes of message ``k`` (for writers that take fixed-size rows at once)."""
        n_rows = len(arrays[0]) if arrays else len(stamps_ns)  # type: ignore[arg-type]
        buf = np.tile(np.frombuffer(self.template, dtype=np.uint8), (n_rows, 1))
        if self.stamp_offset is not None and stamps_ns is not None:
            st = np.asarray(stamps_ns, dtype=np.int64)
            o = self.stamp_offset
            buf[:, o:o + 4] = (st // _NS).astype('<i4').view(np.uint8).reshape(-1, 4)
            buf[:, o + 4:o + 8] = (st % _NS).astype('<u4').view(np.uint8).reshape(-1, 4)
        for (off, n), a in zip(self.arrays, arrays):
            if n:
                vals = np.ascontiguousarray(np.asarray(a, dtype='<f8').reshape(n_rows, n))
                buf[:, off:off + 8 * n] = vals.view(np.uint8).reshape(n_rows, 8 * n)
        return buf
