"""Message <-> array converters with validation: the only place a message field is read.

Incoming messages are checked before anything reaches the core: a bad one raises
:class:`BadInputError` (naming the field, the value and what was expected, with a short
``reason`` used as the diagnostics key ``rejected.<topic>.<reason>``). Outgoing messages are
preallocated once and their arrays written in place through numpy views, so publishing
allocates nothing per message.

The rules (the safety issue): no non-finite number in any field (nor one beyond
:data:`MAX_ABS`); arrays of the expected length; JointState names exactly the expected
joints, each once (any order: the converter reorders to the node's joint order); stamps
strictly increasing per topic and not further in the future than a tolerance beyond the
node's latest known sim time.
"""

from __future__ import annotations

import array
import math
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.validation import FloatArray

#: the reasons a message is rejected; each is a diagnostics key suffix.
REASONS = ('non_finite', 'out_of_range', 'wrong_length', 'wrong_type', 'unknown_joint',
           'missing_joint', 'duplicate_joint', 'stamp_repeat', 'stamp_backwards',
           'stamp_future', 'bad_stamp', 'off_grid', 'not_started', 'malformed',
           'unauthenticated', 'replayed')

_NS = 1_000_000_000
#: the largest magnitude accepted in any array field (rad, rad/s, rad/s², N m, N).
MAX_ABS = 1e9


class BadInputError(ValueError):
    """An input message (or one field of it) is invalid and was not used.

    :param field: the offending field, e.g. ``'position'``, ``'name'``, ``'header.stamp'``.
    :param reason: one of :data:`REASONS`.
    :param message: the full explanation, naming value and expectation.
    """

    def __init__(self, field: str, reason: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.reason = reason


def _short(value: Any, limit: int = 8) -> str:
    try:
        seq = list(value)
    except TypeError:
        return repr(value)
    text = ', '.join(repr(v) for v in seq[:limit])
    return f'[{text}{", ..." if len(seq) > limit else ""}]'


def as_float_array(data: Any, field: str) -> FloatArray:
    """View (for ``array.array('d')``, the type rclpy gives, or a float64 vector, what the raw
    parsers give) or copy of ``data`` as a flat float64 array."""
    if type(data) is np.ndarray and data.dtype == np.float64 and data.ndim == 1:
        return data
    if isinstance(data, array.array) and data.typecode == 'd':
        return np.frombuffer(data, dtype=np.float64)
    try:
        a = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise BadInputError(field, 'wrong_type',
                            f'{field}: expected a sequence of numbers, got {_short(data)}'
                            ) from None
    if a.ndim != 1:
        raise BadInputError(field, 'wrong_type',
                            f'{field}: expected a flat sequence of numbers, got shape {a.shape}')
    return a


def check_finite(a: FloatArray, field: str) -> None:
    """:raises BadInputError: ``non_finite`` if ``a`` holds NaN or ±Inf, ``out_of_range`` if
    a magnitude exceeds :data:`MAX_ABS` (no joint, rate, torque or force is that large, and
    the core's products of such numbers could overflow)."""
    values = a.tolist()
    # Fast accept (a few values: plain Python beats a numpy reduction by ~8x): NaN and inf
    # propagate into the sum, and a sum of magnitudes within the limit bounds each one.
    if sum(map(abs, values)) <= MAX_ABS:
        return
    if not all(map(math.isfinite, values)):
        raise BadInputError(field, 'non_finite',
                            f'{field}: expected finite numbers, got {_short(values)}')
    if max(map(abs, values)) > MAX_ABS:
        raise BadInputError(field, 'out_of_range',
                            f'{field}: expected magnitudes <= {MAX_ABS:g}, got {_short(values)}')


def vector(data: Any, n: int, field: str = 'data') -> FloatArray:
    """``data`` (e.g. ``Float64MultiArray.data``) as a new finite float vector of length n.

    :raises BadInputError: ``wrong_type``, ``wrong_length`` or ``non_finite``.
    """
    a = as_float_array(data, field)
    if a.shape[0] != n:
        raise BadInputError(field, 'wrong_length',
                       f'{field}: expected {n} values, got {a.shape[0]} ({_short(a.tolist())})')
    check_finite(a, field)
    return a.copy()


def stamp_to_ns(stamp: Any, field: str = 'header.stamp') -> int:
    """``builtin_interfaces/Time`` as integer nanoseconds.

    :raises BadInputError: (``bad_stamp``) for a negative second or a nanosecond field >= 1e9.
    """
    sec = stamp.sec
    nsec = stamp.nanosec
    if not (isinstance(sec, int) and isinstance(nsec, int)) or sec < 0 or not 0 <= nsec < _NS:
        raise BadInputError(field, 'bad_stamp',
                       f'{field}: expected sec >= 0 and 0 <= nanosec < 1e9, got '
                       f'sec={sec!r} nanosec={nsec!r}')
    return sec * _NS + nsec


def clock_ns_from_cdr(data: bytes) -> int:
    """The stamp of a serialized ``rosgraph_msgs/Clock`` (CDR: 4-byte encapsulation header,
    int32 sec, uint32 nanosec), so ``/clock`` needs no Python message object.

    :raises BadInputError: (``bad_stamp``) if the buffer is too short or the stamp invalid.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise BadInputError('clock', 'bad_stamp',
                       f'clock: expected a CDR-encoded rosgraph_msgs/Clock, got {len(data)} '
                       f'bytes {bytes(data[:12])!r}')
    sec, nsec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    if sec < 0 or nsec >= _NS:
        raise BadInputError('clock', 'bad_stamp',
                       f'clock: expected sec >= 0 and nanosec < 1e9, got sec={sec} '
                       f'nanosec={nsec}')
    return sec * _NS + nsec


# -- serialized messages (subscriptions with raw=True) ------------------------------------
# The control subscriptions take the CDR bytes and read them here: building a Python
# JointState costs ~18 us, these parsers ~3 us, and the node needs nothing else from it.
# XCDR1 as Fast DDS writes it: a 4-byte encapsulation header (0x00 0x01 = little endian),
# then the body, aligned relative to its own start; a sequence is a uint32 count followed by
# its elements, doubles aligned to 8 only when the sequence is not empty.
_MAX_SEQ = 4096


class RawJointState:
    """The fields of a serialized ``sensor_msgs/JointState`` that the nodes use; arrays are
    read-only float64 views of the message bytes (the reader copies them)."""

    __slots__ = ('effort', 'frame_id', 'name', 'position', 'stamp_ns', 'velocity')

    def __init__(self) -> None:
        self.stamp_ns = 0
        self.frame_id = ''
        self.name: list[str] = []
        self.position: FloatArray = np.empty(0)
        self.velocity: FloatArray = np.empty(0)
        self.effort: FloatArray = np.empty(0)


_LE = (struct.Struct('<I'), struct.Struct('<iI'), np.dtype('<f8'))
_BE = (struct.Struct('>I'), struct.Struct('>iI'), np.dtype('>f8'))


def _malformed(what: str, data: Any) -> BadInputError:
    return BadInputError('cdr', 'malformed',
                         f'cdr: expected a serialized {what}, got {len(data)} bytes that do not '
                         f'parse as one')


class _Cursor:
    __slots__ = ('data', 'end', 'f64', 'i32u32', 'o', 'u32')

    def __init__(self, data: Any, what: str) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise _malformed(what, data)
        self.u32, self.i32u32, self.f64 = _LE if data[1] == 1 else _BE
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
        if c > _MAX_SEQ:
            raise IndexError
        return c

    def string(self) -> str:
        size = self.uint32()
        if size > self.end - self.o:
            raise IndexError
        start = 4 + self.o
        self.o += size
        # the length counts the terminating NUL
        return bytes(self.data[start:start + max(size - 1, 0)]).decode('utf-8')

    def doubles(self) -> FloatArray:
        c = self.count()
        if c == 0:
            return np.empty(0)
        self.align(8)
        if self.o + 8 * c > self.end:
            raise IndexError
        a = np.frombuffer(self.data, dtype=self.f64, count=c, offset=4 + self.o)
        self.o += 8 * c
        return a if self.f64.isnative else a.astype(np.float64)


def parse_joint_state(data: Any) -> RawJointState:
    """A serialized ``sensor_msgs/JointState`` (bytes from a ``raw=True`` subscription).

    :raises BadInputError: (``malformed``) if the bytes do not parse; (``bad_stamp``) for a
        negative second or a nanosecond field >= 1e9.
    """
    cur = _Cursor(data, 'sensor_msgs/JointState')
    out = RawJointState()
    try:
        if cur.end < 8:
            raise IndexError
        sec, nsec = cur.i32u32.unpack_from(data, 4)
        cur.o = 8
        out.frame_id = cur.string()
        out.name = [cur.string() for _ in range(cur.count())]
        out.position = cur.doubles()
        out.velocity = cur.doubles()
        out.effort = cur.doubles()
    except (IndexError, UnicodeDecodeError, struct.error, ValueError):
        raise _malformed('sensor_msgs/JointState', data) from None
    if sec < 0 or nsec >= _NS:
        raise BadInputError('header.stamp', 'bad_stamp',
                            f'header.stamp: expected sec >= 0 and nanosec < 1e9, got '
                            f'sec={sec} nanosec={nsec}')
    out.stamp_ns = sec * _NS + nsec
    return out


def parse_float64_multiarray(data: Any) -> tuple[list[str], FloatArray]:
    """The ``layout.dim`` labels and the ``data`` of a serialized
    ``std_msgs/Float64MultiArray`` (``data`` as a read-only float64 view). The rig's own
    messages carry their tag in the first label (:mod:`.auth`).

    :raises BadInputError: (``malformed``) if the bytes do not parse.
    """
    cur = _Cursor(data, 'std_msgs/Float64MultiArray')
    try:
        labels = []
        for _ in range(cur.count()):  # layout.dim: label, size, stride
            labels.append(cur.string())
            cur.uint32()
            cur.uint32()
        cur.uint32()  # layout.data_offset
        return labels, cur.doubles()
    except (IndexError, UnicodeDecodeError, struct.error, ValueError):
        raise _malformed('std_msgs/Float64MultiArray', data) from None


def parse_float64_array(data: Any) -> FloatArray:
    """The ``data`` of a serialized ``std_msgs/Float64MultiArray`` (layout skipped), as a
    read-only float64 view.

    :raises BadInputError: (``malformed``) if the bytes do not parse.
    """
    return parse_float64_multiarray(data)[1]


class StampCheck:
    """Per-topic stamp rules: strictly increasing, not beyond ``now + tolerance``.

    :meth:`check` only tests; :meth:`accept` records a stamp once the whole message passed,
    so a rejected message does not block a valid one with the same stamp.
    """

    def __init__(self, field: str = 'header.stamp') -> None:
        self.field = field
        self.last_ns: int | None = None

    def check(self, stamp_ns: int, now_ns: int | None, tolerance_ns: int) -> None:
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            reason = 'stamp_repeat' if stamp_ns == last else 'stamp_backwards'
            raise BadInputError(self.field, reason,
                           f'{self.field}: expected a stamp after the previous one '
                           f'({last / _NS:.9f} s), got {stamp_ns / _NS:.9f} s')
        if now_ns is not None and stamp_ns > now_ns + tolerance_ns:
            raise BadInputError(self.field, 'stamp_future',
                           f'{self.field}: expected a stamp at most {tolerance_ns / _NS:g} s '
                           f'after the receiving node clock {now_ns / _NS:.9f} s, got '
                           f'{stamp_ns / _NS:.9f} s')

    def accept(self, stamp_ns: int) -> None:
        self.last_ns = stamp_ns


class JointStateReader:
    """Reads ``sensor_msgs/JointState`` into arrays in the node's joint order.

    :param joints: the expected joint names, in the order the node works in.
    :param required: fields that must hold one value per joint (``position``, ``velocity``,
        ``effort``); the others may be empty or full, and are finite-checked when full.
    """

    FIELDS = ('position', 'velocity', 'effort')

    def __init__(self, joints: Sequence[str], required: Sequence[str] = FIELDS) -> None:
        self.joints = list(joints)
        self.n = len(self.joints)
        self._index = {name: i for i, name in enumerate(self.joints)}
        for f in required:
            if f not in self.FIELDS:
                raise ValueError(f'required: expected fields of {self.FIELDS}, got {f!r}')
        self.required = tuple(required)
        self._optional = tuple(f for f in self.FIELDS if f not in self.required)
        self._names_seen: list[str] | None = None
        self._perm: np.ndarray | None = None  # None: already in order

    def _permutation(self, names: Any) -> np.ndarray | None:
        if names == self._names_seen:  # the common case: the same list as last time
            return self._perm
        try:
            names_l = list(names)
        except TypeError:
            raise BadInputError('name', 'wrong_type',
                           f'name: expected a list of joint names, got {names!r}') from None
        if not all(isinstance(x, str) for x in names_l):
            raise BadInputError('name', 'wrong_type',
                           f'name: expected strings, got {_short(names_l)}')
        if len(set(names_l)) != len(names_l):
            dup = sorted({x for x in names_l if names_l.count(x) > 1})
            raise BadInputError('name', 'duplicate_joint',
                           f'name: joint(s) {dup} appear more than once in {names_l}')
        unknown = [x for x in names_l if x not in self._index]
        if unknown:
            raise BadInputError('name', 'unknown_joint',
                           f'name: unknown joint(s) {unknown}; expected exactly {self.joints}')
        missing = [j for j in self.joints if j not in names_l]
        if missing:
            raise BadInputError('name', 'missing_joint',
                           f'name: missing joint(s) {missing}; expected exactly {self.joints}')
        perm = np.array([names_l.index(j) for j in self.joints], dtype=np.intp)
        self._perm = None if np.array_equal(perm, np.arange(self.n)) else perm
        self._names_seen = names_l
        return self._perm

    def _field(self, msg: Any, f: str, perm: np.ndarray | None, required: bool
               ) -> FloatArray | None:
        a = as_float_array(getattr(msg, f), f)
        size = a.shape[0]
        if size == 0 and not required:
            return None
        if size != self.n:
            raise BadInputError(f, 'wrong_length',
                           f'{f}: expected {self.n} values (one per joint '
                           f'{self.joints}), got {size} ({_short(a.tolist())})')
        check_finite(a, f)
        return a.copy() if perm is None else a[perm]

    def read(self, msg: Any) -> tuple[FloatArray | None, ...]:
        """``(position, velocity, effort)``, each ``(n,)`` in joint order (new arrays), or
        None for an optional field left empty.

        :raises BadInputError: for any violation, naming the field.
        """
        perm = self._permutation(msg.name)
        out: dict[str, FloatArray | None] = {}
        for f in self.required:
            out[f] = self._field(msg, f, perm, True)
        for f in self._optional:
            out[f] = self._field(msg, f, perm, False)
        return out['position'], out['velocity'], out['effort']


_EMPTY: FloatArray = np.empty(0)


def _buffer(n: int) -> tuple[array.array, FloatArray]:
    buf = array.array('d', bytes(8 * n))
    return buf, np.frombuffer(buf, dtype=np.float64)


class JointStateWriter:
    """One preallocated ``sensor_msgs/JointState`` whose arrays are written in place.

    :param msg_type: the JointState class (passed in so this module needs no message import).
    :param joints: names, in the order the arrays are given.
    :param fields: which of position/velocity/effort are filled (the others stay empty).
    """

    def __init__(self, msg_type: type, joints: Sequence[str],
                 fields: Sequence[str] = JointStateReader.FIELDS) -> None:
        n = len(joints)
        # check_fields=True makes the setters keep our array.array objects instead of copying.
        self.msg = msg_type(check_fields=True)
        self.msg.name = list(joints)
        self._views: dict[str, FloatArray] = {}
        for f in fields:
            buf, view = _buffer(n)
            setattr(self.msg, f, buf)
            self._views[f] = view
        self._stamp = self.msg.header.stamp

    def arrays(self) -> tuple[FloatArray, ...]:
        """``(position, velocity, effort)`` as written (an unfilled field is empty)."""
        return tuple(self._views.get(f, _EMPTY) for f in JointStateReader.FIELDS)

    def set_frame_id(self, frame_id: str) -> None:
        """``header.frame_id`` of the next publish (the rig's tag, :mod:`.auth`)."""
        self.msg.header.frame_id = frame_id

    def write(self, stamp_ns: int, position: FloatArray | None = None,
              velocity: FloatArray | None = None, effort: FloatArray | None = None) -> Any:
        """Fill the message and return it (the same object every call)."""
        st = self._stamp
        st.sec, st.nanosec = divmod(stamp_ns, _NS)
        v = self._views
        if position is not None:
            v['position'][:] = position
        if velocity is not None:
            v['velocity'][:] = velocity
        if effort is not None:
            v['effort'][:] = effort
        return self.msg


class Float64ArrayWriter:
    """One preallocated ``std_msgs/Float64MultiArray`` of ``n`` values, written in place."""

    def __init__(self, msg_type: type, n: int, dim_type: type | None = None) -> None:
        self.msg = msg_type(check_fields=True)
        buf, self._view = _buffer(n)
        self.msg.data = buf
        self._dim: Any = None
        if dim_type is not None:
            self._dim = dim_type(label='', size=n, stride=n)

    @property
    def values(self) -> FloatArray:
        """The data as written."""
        return self._view

    def set_label(self, label: str) -> None:
        """One ``layout.dim`` entry (label, size = stride = n) carrying ``label`` (the rig's
        tag, :mod:`.auth`); needs ``dim_type`` (``std_msgs/MultiArrayDimension``)."""
        if self._dim is None:
            raise ValueError('set_label: construct the writer with dim_type')
        self._dim.label = label
        if not self.msg.layout.dim:
            self.msg.layout.dim = [self._dim]

    def write(self, values: FloatArray) -> Any:
        self._view[:] = values
        return self.msg


def finite_or_none(x: float) -> float | None:
    """``x`` if finite, else None (for metrics and diagnostics that must not show NaN)."""
    return x if math.isfinite(x) else None
