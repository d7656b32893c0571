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

Longer than 400 lines because the readers, the writers and the writers' serialized form
(:func:`wire_form`) are one contract on the same few message types: what a writer sends is
what a reader accepts, and a change to one is checked against the other here.
"""

from __future__ import annotations

import array
import math
import struct
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..bag.codec import (
    MAX_SEQ,
    RawJointState,
    clock_ns_from_cdr,
    parse_float64_array,
    parse_float64_multiarray,
    parse_joint_state,
)
from ..bag.errors import BadInputError
from ..core.validation import FloatArray

#: what a writer takes: an array, or the core's component form (a tuple of floats)
Values = FloatArray | Sequence[float]

# The raw subscriptions' parsers live in the CDR codec (bag/codec.py); they are re-exported
# here so a node imports every message converter from one place.
__all__ = [
    'MAX_ABS', 'MAX_SEQ', 'REASONS', 'BadInputError', 'Float64ArrayWriter', 'JointStateReader',
    'JointStateWriter', 'RawJointState', 'StampCheck', 'Values', 'as_float_array', 'check_finite',
    'clock_ns_from_cdr', 'components', 'finite_or_none', 'parse_float64_array',
    'parse_float64_multiarray', 'parse_joint_state', 'stamp_to_ns', 'sum_sq', 'vector',
    'wire_form',
]

#: the reasons a message is rejected; each is a diagnostics key suffix.
REASONS = ('non_finite', 'out_of_range', 'wrong_length', 'wrong_type', 'unknown_joint',
           'missing_joint', 'duplicate_joint', 'stamp_repeat', 'stamp_backwards',
           'stamp_future', 'bad_stamp', 'off_grid', 'not_started', 'malformed',
           'unauthenticated', 'replayed')

_NS = 1_000_000_000
#: the largest magnitude accepted in any array field (rad, rad/s, rad/s², N m, N).
MAX_ABS = 1e9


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


def components(data: Any, n: int, field: str = 'data') -> tuple[float, ...]:
    """:func:`vector` in the core's component form (a tuple of floats, core/linalg.py), for
    a node that calls a ``*_c`` method straight.

    :raises BadInputError: ``wrong_type``, ``wrong_length`` or ``non_finite``.
    """
    a = as_float_array(data, field)
    if a.shape[0] != n:
        raise BadInputError(field, 'wrong_length',
                            f'{field}: expected {n} values, got {a.shape[0]} '
                            f'({_short(a.tolist())})')
    values = a.tolist()
    if not sum(map(abs, values)) <= MAX_ABS:  # the fast accept of check_finite
        check_finite(a, field)
    return tuple(values)


def sum_sq(*parts: Values) -> float:
    """``Σ x²`` over the components of ``parts``: not finite when any is NaN or ±Inf (or
    their squares overflow), the nodes' divergence test on their state and outputs."""
    return sum([x * x for p in parts for x in p])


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

    def _read_fast(self, msg: Any, perm: np.ndarray | None
                   ) -> tuple[FloatArray | None, ...] | None:
        """:meth:`read` of a message whose fields are all float64 vectors of the right
        sizes and whose values pass :func:`check_finite` taken together (then each one
        does); None for anything else, which :meth:`read` checks field by field."""
        n = self.n
        arrays: list[Any] = []
        values: list[float] = []
        for f in self.FIELDS:
            a = getattr(msg, f)
            if type(a) is not np.ndarray or a.dtype != np.float64 or a.ndim != 1:
                return None
            size = a.shape[0]
            if size == 0 and f not in self.required:
                arrays.append(None)
            elif size == n:
                values += a.tolist()
                arrays.append(a.copy() if perm is None else a[perm])
            else:
                return None
        if not sum(map(abs, values)) <= MAX_ABS:
            return None
        return tuple(arrays)

    def read(self, msg: Any) -> tuple[FloatArray | None, ...]:
        """``(position, velocity, effort)``, each ``(n,)`` in joint order (new arrays), or
        None for an optional field left empty.

        :raises BadInputError: for any violation, naming the field.
        """
        perm = self._permutation(msg.name)
        fast = self._read_fast(msg, perm)
        if fast is not None:
            return fast
        out: dict[str, FloatArray | None] = {}
        for f in self.required:
            out[f] = self._field(msg, f, perm, True)
        for f in self._optional:
            out[f] = self._field(msg, f, perm, False)
        return out['position'], out['velocity'], out['effort']


_EMPTY: FloatArray = np.empty(0)


def _buffer(n: int) -> tuple[array.array[float], FloatArray]:
    buf = array.array('d', bytes(8 * n))
    return buf, np.frombuffer(buf, dtype=np.float64)


class _Wire:
    """A writer's message serialized once by rclpy; each :meth:`fill` writes the parts that
    vary (stamp, the one free string: frame id or tag label, the float arrays) into a copy.

    :param kind: ``joint_state`` or ``float64_array``.
    :param fields: the writer's float fields, in the order :meth:`fill` gets them.
    :param free: whether the message has its free string (a Float64MultiArray without a
        ``layout.dim`` entry has none).
    """

    def __init__(self, msg: Any, kind: str, fields: Sequence[str], *, free: bool = True
                 ) -> None:
        from rclpy.serialization import serialize_message

        from ..bag.codec import padding_spans, variable_spans

        raw = serialize_message(msg)
        strings, arrays, end = variable_spans(raw, kind)
        # what a publish of the message object sends: the message, without the bytes
        # serialize_message may leave after it, and zeros in its alignment padding
        self.buf = bytearray(raw[:end])
        for at, size in padding_spans(raw, kind):
            self.buf[at:at + size] = bytes(size)
        self.stamp = struct.Struct('<iI' if raw[1] & 1 else '>iI')
        f64 = np.dtype('<f8' if raw[1] & 1 else '>f8')
        self.free_at, self.free_len = strings[0] if free and strings else (0, -1)
        # JointState: position, velocity, effort in the message; the writer's unfilled
        # fields are empty there (no view)
        spans = (dict(zip(JointStateReader.FIELDS, arrays, strict=True))
                 if kind == 'joint_state' else {'data': arrays[0]})
        self.fields = list(fields)
        self.views = [np.frombuffer(self.buf, dtype=f64, count=spans[f][1], offset=spans[f][0])
                      for f in self.fields]

    def fill(self, stamp_ns: int | None, free: bytes | None, arrays: Sequence[FloatArray]
             ) -> bytes:
        buf = self.buf
        if stamp_ns is not None:
            self.stamp.pack_into(buf, 4, *divmod(stamp_ns, _NS))
        if free:
            buf[self.free_at:self.free_at + self.free_len] = free
        for view, a in zip(self.views, arrays, strict=True):
            view[:] = a
        return bytes(buf)


#: the live writers (weak references) by the id of their message, for :func:`wire_form`
#: (a plain dict: a WeakValueDictionary lookup costs a Python call per publish)
_WRITERS: dict[int, weakref.ref[Any]] = {}


def _register(writer: Any) -> None:
    key = id(writer.msg)
    _WRITERS[key] = ref = weakref.ref(writer)
    weakref.finalize(writer, _forget, key, ref)


def _forget(key: int, ref: weakref.ref[Any]) -> None:
    if _WRITERS.get(key) is ref:
        del _WRITERS[key]


def wire_form(msg: Any) -> Any:
    """What to hand ``Publisher.publish`` for ``msg``: a writer's message as its serialized
    bytes (rclpy publishes ``bytes`` as they are, skipping the conversion of the message
    object: ~10 us of a ~25 us JointState publish here), any other message unchanged."""
    if type(msg) is bytes:
        return msg
    ref = _WRITERS.get(id(msg))
    w = None if ref is None else ref()
    if w is None or w.msg is not msg:
        return msg
    return w.serialized()


class JointStateWriter:
    """One preallocated ``sensor_msgs/JointState`` whose arrays are written in place.

    :param msg_type: the JointState class (passed in so this module needs no message import).
    :param joints: names, in the order the arrays are given.
    :param fields: which of position/velocity/effort are filled (the others stay empty).
    """

    def __init__(self, msg_type: type, joints: Sequence[str],
                 fields: Sequence[str] = JointStateReader.FIELDS) -> None:
        n = len(joints)
        #: the joint names, as the tag covers them (:mod:`.auth`)
        self.names = tuple(joints)
        # check_fields=True makes the setters keep our array.array objects instead of copying.
        self.msg = msg_type(check_fields=True)
        self.msg.name = list(joints)
        self._views: dict[str, FloatArray] = {}
        for f in fields:
            buf, view = _buffer(n)
            setattr(self.msg, f, buf)
            self._views[f] = view
        self._arrays = tuple(self._views.get(f, _EMPTY) for f in JointStateReader.FIELDS)
        self._stamp = self.msg.header.stamp
        self._stamp_ns = 0
        self._frame_id = b''
        self._wire: _Wire | None = None
        self._filled: list[FloatArray] = []  # the views the wire's fields are filled from
        self._bytes: bytes | None = None  # serialized() since the last change
        _register(self)

    def arrays(self) -> tuple[FloatArray, ...]:
        """``(position, velocity, effort)`` as written (an unfilled field is empty)."""
        return self._arrays

    def set_frame_id(self, frame_id: str) -> None:
        """``header.frame_id`` of the next publish (the rig's tag, :mod:`.auth`)."""
        self.msg.header.frame_id = frame_id
        self._frame_id = frame_id.encode()
        self._bytes = None

    def write(self, stamp_ns: int, position: Values | None = None,
              velocity: Values | None = None, effort: Values | None = None) -> Any:
        """Fill the message and return it (the same object every call)."""
        st = self._stamp
        st.sec, st.nanosec = divmod(stamp_ns, _NS)
        self._stamp_ns = stamp_ns
        self._bytes = None
        v = self._views
        if position is not None:
            v['position'][:] = position
        if velocity is not None:
            v['velocity'][:] = velocity
        if effort is not None:
            v['effort'][:] = effort
        return self.msg

    def serialized(self) -> bytes:
        """The message as written, serialized: the bytes ``serialize_message(self.msg)``
        gives, from a template of its layout (rebuilt when the frame id's length changes),
        so that publishing it skips rclpy's message conversion (:func:`wire_form`). Kept
        until the next :meth:`write` or :meth:`set_frame_id` (the tag and the publish of
        one message share it)."""
        data = self._bytes
        if data is not None:
            return data
        fid = self._frame_id
        w = self._wire
        if w is None or w.free_len != len(fid):
            w = self._wire = _Wire(self.msg, 'joint_state',
                                   [f for f in JointStateReader.FIELDS if f in self._views])
            self._filled = [self._views[f] for f in w.fields]
        data = self._bytes = w.fill(self._stamp_ns, fid, self._filled)
        return data


class Float64ArrayWriter:
    """One preallocated ``std_msgs/Float64MultiArray`` of ``n`` values, written in place."""

    def __init__(self, msg_type: type, n: int, dim_type: type | None = None) -> None:
        self.msg = msg_type(check_fields=True)
        buf, self._view = _buffer(n)
        self.msg.data = buf
        self._dim: Any = None
        if dim_type is not None:
            self._dim = dim_type(label='', size=n, stride=n)
        self._label: bytes | None = None  # None: no layout.dim entry yet
        self._wire: _Wire | None = None
        self._bytes: bytes | None = None  # serialized() since the last change
        _register(self)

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
        self._label = label.encode()
        self._bytes = None

    def write(self, values: Values) -> Any:
        self._view[:] = values
        self._bytes = None
        return self.msg

    def serialized(self) -> bytes:
        """The message as written, serialized (see :meth:`JointStateWriter.serialized`)."""
        data = self._bytes
        if data is not None:
            return data
        label = self._label
        w = self._wire
        if w is None or w.free_len != (-1 if label is None else len(label)):
            w = self._wire = _Wire(self.msg, 'float64_array', ['data'],
                                   free=label is not None)
        data = self._bytes = w.fill(None, label, (self._view,))
        return data


def finite_or_none(x: float) -> float | None:
    """``x`` if finite, else None (for metrics and diagnostics that must not show NaN)."""
    return x if math.isfinite(x) else None
