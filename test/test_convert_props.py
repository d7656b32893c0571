"""Property tests of the message -> array converters and of the core updates fed through
them: whatever arrives, the outcome is a clean :class:`BadInputError` or a finite result."""

from __future__ import annotations

import array
import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleop_ndob_ros.core.ndob import NonlinearDisturbanceObserver
from teleop_ndob_ros.core.plant import SimulatedArm
from teleop_ndob_ros.core.profiles import Constant
from teleop_ndob_ros.core.robot import TwoLinkArm, TwoLinkParams
from teleop_ndob_ros.core.simulation import saturate
from teleop_ndob_ros.core.ttc import TrajectoryTrackingController
from teleop_ndob_ros.nodes.convert import (
    MAX_ABS,
    REASONS,
    BadInputError,
    JointStateReader,
    StampCheck,
    clock_ns_from_cdr,
    stamp_to_ns,
    vector,
)

JOINTS = ['joint1', 'joint2']
SETTINGS = settings(max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

any_float = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(min_value=-MAX_ABS, max_value=MAX_ABS, allow_nan=False)
junk = st.one_of(st.none(), st.text(max_size=3), st.booleans(),
                 st.lists(st.integers(), max_size=2))
float_lists = st.lists(any_float, max_size=5)
data_values = st.one_of(
    float_lists,
    float_lists.map(lambda v: array.array('d', v)),
    st.lists(st.one_of(any_float, junk), max_size=4),
    junk,
)
names = st.one_of(
    st.permutations(JOINTS).map(list),
    st.lists(st.sampled_from([*JOINTS, 'jointX', '']), max_size=4),
    st.lists(st.one_of(st.text(max_size=3), st.none()), max_size=3),
)


def _finite_or_rejected(fn, *args):
    try:
        out = fn(*args)
    except BadInputError as exc:
        assert exc.reason in REASONS and str(exc)
        return None
    return out


@SETTINGS
@given(data=data_values, n=st.integers(0, 4))
def test_vector_is_finite_of_the_right_length_or_rejected(data, n):
    out = _finite_or_rejected(vector, data, n, 'data')
    if out is not None:
        assert out.shape == (n,) and out.dtype == np.float64
        assert np.isfinite(out).all() and np.all(np.abs(out) <= MAX_ABS)


@SETTINGS
@given(name=names, position=data_values, velocity=data_values, effort=data_values,
       required=st.sampled_from([('position', 'velocity', 'effort'), ('position', 'velocity'),
                                 ('effort',)]))
def test_joint_state_reader_orders_by_name_or_rejects(name, position, velocity, effort,
                                                      required):
    reader = JointStateReader(JOINTS, required=required)
    msg = SimpleNamespace(name=name, position=position, velocity=velocity, effort=effort)
    out = _finite_or_rejected(reader.read, msg)
    if out is None:
        return
    assert sorted(name) == JOINTS
    for f, arr in zip(('position', 'velocity', 'effort'), out):
        if arr is None:
            assert f not in required and len(getattr(msg, f)) == 0
            continue
        assert arr.shape == (2,) and np.isfinite(arr).all()
        src = np.asarray(getattr(msg, f), dtype=float)
        for i, j in enumerate(JOINTS):
            assert arr[i] == src[name.index(j)]


@SETTINGS
@given(name=names, position=float_lists, velocity=float_lists, effort=float_lists)
def test_joint_state_reader_on_real_messages(name, position, velocity, effort):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = [x if isinstance(x, str) else 'none' for x in name]
    msg.position, msg.velocity, msg.effort = position, velocity, effort
    out = _finite_or_rejected(JointStateReader(JOINTS).read, msg)
    if out is not None:
        assert all(a is not None and np.isfinite(a).all() for a in out)


@SETTINGS
@given(sec=st.integers(-2**40, 2**40), nsec=st.integers(-2**33, 2**33))
def test_stamp_to_ns(sec, nsec):
    out = _finite_or_rejected(stamp_to_ns, SimpleNamespace(sec=sec, nanosec=nsec))
    if out is not None:
        assert out >= 0 and out == sec * 10**9 + nsec and 0 <= nsec < 10**9


@SETTINGS
@given(data=st.binary(max_size=20))
def test_clock_cdr_parser_on_random_bytes(data):
    out = _finite_or_rejected(clock_ns_from_cdr, data)
    if out is not None:
        assert isinstance(out, int) and out >= 0


@SETTINGS
@given(sec=st.integers(0, 2**31 - 1), nsec=st.integers(0, 10**9 - 1))
def test_clock_cdr_parser_matches_rclpy_serialization(sec, nsec):
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    m = Clock()
    m.clock.sec, m.clock.nanosec = sec, nsec
    assert clock_ns_from_cdr(serialize_message(m)) == sec * 10**9 + nsec


def test_clock_cdr_big_endian():
    data = bytes([0, 0, 0, 0]) + struct.pack('>iI', 7, 5)
    assert clock_ns_from_cdr(data) == 7 * 10**9 + 5


@SETTINGS
@given(stamps=st.lists(st.integers(0, 10**10), max_size=20), now=st.integers(0, 10**10))
def test_stamp_check_accepts_only_increasing_stamps_up_to_the_tolerance(stamps, now):
    check = StampCheck()
    accepted = []
    for s in stamps:
        try:
            check.check(s, now, 1000)
        except BadInputError as exc:
            assert exc.reason in ('stamp_repeat', 'stamp_backwards', 'stamp_future')
            continue
        check.accept(s)
        accepted.append(s)
    assert accepted == sorted(set(accepted)) and all(s <= now + 1000 for s in accepted)


# -- the core fed via the converters ---------------------------------------------------------
SLAVE = TwoLinkArm(TwoLinkParams(payload_kg=30.0))
L = np.array([[0.0, -1.0], [100.0, 10.0]])
# Mostly well-formed (so the core really runs), sometimes anything.
state_values = st.one_of(st.lists(finite, min_size=2, max_size=2),
                         st.lists(st.one_of(finite, any_float), max_size=3))
_good = st.lists(finite, min_size=2, max_size=2)
states = st.one_of(st.tuples(_good, _good, _good),
                   st.tuples(state_values, state_values, state_values))


def _state(values):
    return JointStateReader(JOINTS).read(SimpleNamespace(
        name=JOINTS, position=values[0], velocity=values[1], effort=values[2]))


@SETTINGS
@given(a=states,
       b=states,
       h=st.sampled_from([1e-4, 1e-3, 5e-3]))
def test_ndob_update_via_converters_is_finite_or_rejected(a, b, h):
    s0 = _finite_or_rejected(_state, a)
    s1 = _finite_or_rejected(_state, b)
    if s0 is None or s1 is None:
        return
    obs = NonlinearDisturbanceObserver(SLAVE, L)
    with np.errstate(over='raise', invalid='raise', divide='raise'):
        d0 = obs.reset(s0[0], s0[1])
        d1 = obs.update(s1[0], s1[1], s1[2], h)
    assert np.isfinite(d0).all() and np.isfinite(d1).all()


@SETTINGS
@given(slave=states,
       master=states,
       qdd=st.one_of(_good, state_values), d_hat=st.one_of(_good, state_values))
def test_ttc_torque_via_converters_is_finite_or_rejected(slave, master, qdd, d_hat):
    s = _finite_or_rejected(_state, slave)
    m = _finite_or_rejected(_state, master)
    a = _finite_or_rejected(vector, qdd, 2)
    d = _finite_or_rejected(vector, d_hat, 2)
    if s is None or m is None or a is None or d is None:
        return
    ctl = TrajectoryTrackingController(SLAVE, 10 * np.eye(2), 10 * np.eye(2),
                                       torque_limit_Nm=np.array([1000.0, 1000.0]))
    with np.errstate(over='raise', invalid='raise', divide='raise'):
        tau = ctl.torque(s[0], s[1], m[0], m[1], a, d)
    assert np.isfinite(tau).all() and np.all(np.abs(tau) <= 1000.0)


@SETTINGS
@given(state=states, cmd=st.one_of(_good, state_values))
def test_slave_step_via_converters_is_finite_or_rejected(state, cmd):
    s = _finite_or_rejected(_state, state)
    tau = _finite_or_rejected(vector, cmd, 2)
    if s is None or tau is None:
        return
    arm = SimulatedArm(SLAVE, s[0], s[1], disturbance=Constant(np.array([10.0, 50.0])))
    arm.step(0.0, saturate(tau, np.array([1000.0, 1000.0])), 1e-3)
    assert np.isfinite(arm.x).all()


@pytest.mark.parametrize('bad', [[math.nan, 0.0], [0.0, math.inf], [2 * MAX_ABS, 0.0]])
def test_bad_values_name_the_field_and_value(bad):
    with pytest.raises(BadInputError, match=r'data: expected .*(nan|inf|2e\+09|2000000000)'):
        vector(bad, 2, 'data')


# -- the raw (CDR) parsers the control subscriptions use ------------------------------------
text = st.text(alphabet=st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
               max_size=6)


@SETTINGS
@given(sec=st.integers(0, 2**31 - 1), nsec=st.integers(0, 10**9 - 1), frame=text,
       name=st.lists(text, max_size=4), position=float_lists, velocity=float_lists,
       effort=float_lists)
def test_parse_joint_state_equals_rclpy_deserialization(sec, nsec, frame, name, position,
                                                        velocity, effort):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from teleop_ndob_ros.nodes.convert import parse_joint_state

    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.header.frame_id = frame
    m.name, m.position, m.velocity, m.effort = name, position, velocity, effort
    raw = parse_joint_state(serialize_message(m))
    assert raw.stamp_ns == sec * 10**9 + nsec and raw.frame_id == frame and raw.name == name
    for got, want in ((raw.position, position), (raw.velocity, velocity),
                      (raw.effort, effort)):
        assert np.array_equal(got, np.array(want, dtype=float), equal_nan=True)


@SETTINGS
@given(dims=st.lists(st.tuples(text, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)),
                     max_size=3),
       offset=st.integers(0, 2**32 - 1), data=float_lists)
def test_parse_float64_array_equals_rclpy_deserialization(dims, offset, data):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from teleop_ndob_ros.nodes.convert import parse_float64_array

    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=a, size=b, stride=c) for a, b, c in dims]
    m.layout.data_offset = offset
    m.data = data
    assert np.array_equal(parse_float64_array(serialize_message(m)),
                          np.array(data, dtype=float), equal_nan=True)


def _serialized_joint_state():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    m = JointState()
    m.name, m.position, m.velocity, m.effort = JOINTS, [0.1, 0.2], [0.3, 0.4], [1.0, 2.0]
    return serialize_message(m)


@SETTINGS
@given(cut=st.integers(0, 120), flips=st.lists(st.tuples(st.integers(0, 119),
                                                         st.integers(0, 255)), max_size=4),
       junk=st.binary(max_size=40))
def test_raw_parsers_on_damaged_bytes_reject_cleanly(cut, flips, junk):
    from teleop_ndob_ros.nodes.convert import parse_float64_array, parse_joint_state

    b = bytearray(_serialized_joint_state())
    for i, v in flips:
        if i < len(b):
            b[i] = v
    for data in (bytes(b[:cut]), bytes(b), junk):
        for parse in (parse_joint_state, parse_float64_array):
            out = _finite_or_rejected(parse, data)
            if out is None:
                continue
            if parse is parse_joint_state:
                reader_out = _finite_or_rejected(JointStateReader(JOINTS).read, out)
                if reader_out is not None:
                    assert all(np.isfinite(a).all() for a in reader_out if a is not None)
            else:
                assert out.ndim == 1


def test_rosbags_refuses_rmw_bytes_that_the_codec_reads() -> None:
    # Why bag/codec.py keeps its own per-message parser: rosbags' deserialize_cdr refuses
    # a message followed by more than 3 bytes, which is what rmw_fastrtps hands over.
    from rclpy.serialization import serialize_message
    from rosbags.serde import SerdeError
    from sensor_msgs.msg import JointState

    from teleop_ndob_ros.bag.codec import jazzy_typestore, parse_joint_state

    data = serialize_message(JointState())
    with pytest.raises(SerdeError, match='size mismatch'):
        jazzy_typestore().deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    assert parse_joint_state(data).name == []


@SETTINGS
@given(sec=st.integers(0, 2**31 - 1), nsec=st.integers(0, 10**9 - 1), frame=text,
       name=st.lists(text, max_size=4), position=float_lists, effort=float_lists)
def test_codec_parse_equals_the_benchs_rosbags_reference(sec, nsec, frame, name, position,
                                                         effort):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from teleop_ndob_ros.bag.bench import rosbags_parse_joint_state
    from teleop_ndob_ros.bag.codec import parse_joint_state

    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.header.frame_id, m.name, m.position, m.effort = frame, name, position, effort
    data = serialize_message(m)
    ours, ref = parse_joint_state(data), rosbags_parse_joint_state(data)
    assert (ours.stamp_ns, ours.frame_id, ours.name) == (ref.stamp_ns, ref.frame_id, ref.name)
    for f in ('position', 'velocity', 'effort'):
        assert np.array_equal(getattr(ours, f), getattr(ref, f), equal_nan=True)


def test_codec_bench_gives_both_figures_of_each_job() -> None:
    from teleop_ndob_ros.bag.bench import codec_figures

    figs = codec_figures(50)
    for job in ('parse', 'clock', 'columns', 'encode'):
        assert figs[f'{job}_ours_s'] > 0 and figs[f'{job}_rosbags_s'] > 0
        assert figs[f'{job}_ratio'] == figs[f'{job}_rosbags_s'] / figs[f'{job}_ours_s']


def _parse_outcome(parse, data):
    try:
        out = parse(data)
    except BadInputError as exc:
        return ('rejected', exc.reason)
    if isinstance(out, tuple):  # parse_float64_multiarray: (labels, data)
        return (out[0], out[1].astype('<f8').tobytes())  # bytes: NaN equals itself
    return (out.stamp_ns, out.frame_id, out.name,
            *(getattr(out, f).astype('<f8').tobytes() for f in JointStateReader.FIELDS))


@pytest.mark.parametrize('kind', ['joint_state', 'float64_multiarray'])
def test_codec_learnt_layouts_parse_as_the_cursor_does(kind):
    # The per-message parsers read a message of a layout seen before at its known offsets
    # (bag/codec.py, _Shape). Every one-byte change of such a message (same length) must
    # parse as the full cursor parse does with nothing learnt: the same fields, or the same
    # rejection.
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from teleop_ndob_ros.bag import codec

    if kind == 'joint_state':
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 3, 5000
        m.header.frame_id = 'tg1:' + '0123456789abcdef' * 2
        m.name, m.position, m.velocity, m.effort = JOINTS, [0.1, 0.2], [0.3, 0.4], [1.0, 2.0]
        parse, cache = codec.parse_joint_state, codec._js_shapes
    else:
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label='tg1:00000000000000001234:abcd', size=2,
                                            stride=2)]
        m.data = [0.5, -1.5]
        parse, cache = codec.parse_float64_multiarray, codec._fm_shapes
    good = serialize_message(m)
    for i in range(len(good)):
        for v in (0x00, 0x01, 0x7f, 0xc3, 0xff):
            b = bytearray(good)
            b[i] = v
            data = bytes(b)
            cache.clear()
            parse(good)  # learnt: the layout of the unchanged message
            warm = _parse_outcome(parse, data)
            cache.clear()
            cold = _parse_outcome(parse, data)
            assert warm == cold, (i, v)
    cache.clear()
    assert _parse_outcome(parse, good) == _parse_outcome(parse, good)  # cold, then warm


@SETTINGS
@given(steps=st.lists(st.tuples(st.integers(0, 2**62),
                                st.sampled_from(['', 'a', 'tg1:' + 'f' * 32, 'é' * 3]),
                                st.lists(finite, min_size=2, max_size=2)),
                      min_size=1, max_size=4))
def test_writers_serialized_form_is_rclpys(steps):
    # Publishing a writer's message as bytes (nodes/convert.py wire_form) must send the
    # message rclpy would have serialized from the message object, whatever was written,
    # including frame ids and labels whose length changes between messages.
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from teleop_ndob_ros.bag.codec import (
        float64_array_layout,
        joint_state_layout,
        padding_spans,
    )
    from teleop_ndob_ros.nodes.convert import Float64ArrayWriter, JointStateWriter, wire_form

    full = JointStateWriter(JointState, JOINTS)
    effort = JointStateWriter(JointState, JOINTS, fields=('effort',))
    tagged = Float64ArrayWriter(Float64MultiArray, 2, MultiArrayDimension)
    plain = Float64ArrayWriter(Float64MultiArray, 2)
    for stamp, text, values in steps:
        stamp %= 2**31 * 10**9
        v = np.array(values)
        full.write(stamp, v, -v, 2 * v)
        effort.write(stamp, effort=v)
        tagged.write(v)
        plain.write(-v)
        if text:
            full.set_frame_id(text)
            tagged.set_label(text)
        for w in (full, effort, tagged, plain):
            ours, rclpys = wire_form(w.msg), serialize_message(w.msg)
            # equal but for the padding bytes, which rclpy leaves uninitialised, and the
            # bytes serialize_message may leave after the message (a publish does not send
            # them: the columnar bag reader checks that a message ends where its bytes do)
            assert len(ours) <= len(rclpys)
            assert joint_state_layout(ours) if w in (full, effort) else \
                float64_array_layout(ours)
            assert deserialize_message(ours, type(w.msg)) == w.msg
            kind = 'joint_state' if w in (full, effort) else 'float64_array'
            assert all(ours[a:a + n] == bytes(n) for a, n in padding_spans(ours, kind))
            assert deserialize_message(rclpys, type(w.msg)) == w.msg
    other = JointState()
    assert wire_form(other) is other
