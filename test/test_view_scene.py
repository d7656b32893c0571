"""The scene's fast JointState decoding agrees with rosbags on every layout it meets."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_ndob_ros.view.messages import JointStateDecoder, joint_state_arrays, typestore


def _msg(stamp: int, names: list[str], p: list[float], v: list[float], e: list[float],
         frame_id: str = 'base') -> bytes:
    t = typestore().types
    msg = t['sensor_msgs/msg/JointState'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame_id),
        name=names, position=np.array(p), velocity=np.array(v), effort=np.array(e))
    return bytes(typestore().serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def test_one_decoder_follows_a_topic_whose_layout_changes() -> None:
    rng = np.random.default_rng(4)
    decode = JointStateDecoder()
    layouts = [(['a', 'b'], 2, 2, 0), (['a', 'b'], 2, 0, 2), (['a', 'b'], 0, 2, 2),
               (['ab', 'c'], 2, 2, 2), (['a'], 1, 1, 1), ([], 0, 0, 0), (['a', 'b'], 2, 2, 0),
               (['a', 'b'], 2, 1, 3), (['a', 'b'], 2, 3, 1), (['a', 'b'], 2, 2, 2)]
    for k in range(200):
        names, n_p, n_v, n_e = layouts[k % len(layouts)] if k % 5 else layouts[0]
        p, v, e = (rng.normal(size=n).tolist() for n in (n_p, n_v, n_e))
        stamp = 10**9 + 7 * k
        data = _msg(stamp, names, p, v, e)
        want = typestore().deserialize_cdr(data, 'sensor_msgs/msg/JointState')
        got = decode(data)
        assert got[0] == stamp
        for arr, ref in zip(got[1:], (want.position, want.velocity, want.effort)):
            np.testing.assert_array_equal(arr, ref)


def test_a_new_frame_id_text_in_every_message_is_read_without_a_new_layout(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # The rig tags each message in its frame id (nodes/auth.py): same length, new text. The
    # decoder reads such a stream with the layout of its first message, and still agrees
    # with rosbags when the frame id's length, the names or the counts change.
    from teleop_ndob_ros.view import messages

    parsed: list[int] = []
    real = messages.joint_state_layout

    def counting(data: bytes) -> object:
        parsed.append(len(data))
        return real(data)

    monkeypatch.setattr(messages, 'joint_state_layout', counting)
    rng = np.random.default_rng(11)
    decode = JointStateDecoder()
    frames = [f'ndob1:{k:016x}' for k in rng.integers(0, 2**62, size=60)]
    for k, frame in enumerate(frames):
        names = ['j1', 'j2'] if k < 40 else ['j1', 'k2']  # same length, other text
        if k >= 50:
            frame = frame + 'xyz'  # the frame id's length changes: the offsets move
        p, v, e = rng.normal(size=(3, 2)).tolist()
        data = _msg(10**9 + k, names, p, v, e, frame_id=frame)
        want = typestore().deserialize_cdr(data, 'sensor_msgs/msg/JointState')
        got = decode(data)
        assert got[0] == 10**9 + k
        for arr, ref in zip(got[1:], (want.position, want.velocity, want.effort)):
            np.testing.assert_array_equal(arr, ref)
    assert len(parsed) == 3, parsed  # the first message, the new names, the longer frame id


def test_bytes_that_are_no_joint_state_are_refused() -> None:
    with pytest.raises(ValueError, match='not a sensor_msgs/JointState'):
        joint_state_arrays(b'\x00\x01\x00\x00' + b'\x07' * 9)


def test_the_tracking_error_message_is_rosbags_own_bytes() -> None:
    from teleop_ndob_ros.view.messages import _joint_state_rosbags, joint_state_message

    rng = np.random.default_rng(9)
    for names in (['joint1', 'joint2'], ['a'], ['shoulder_pan', 'elbow', 'w1', 'w2', 'w3', 'x']):
        for stamp in (0, 1, 10**9 - 1, 1_797_318_993_751_128_706):
            q, qd = rng.normal(size=(2, len(names)))
            assert joint_state_message(stamp, names, q, qd) == \
                _joint_state_rosbags(stamp, names, q, qd)
    # a length that does not fit the names goes through rosbags as before
    assert joint_state_message(5, ['a', 'b'], [1.0], [2.0]) == \
        _joint_state_rosbags(5, ['a', 'b'], [1.0], [2.0])


def test_warm_up_changes_nothing_the_scene_writes() -> None:
    from teleop_ndob_ros.config import load_config, resolve
    from teleop_ndob_ros.view.scene import scene_for_rig

    rig = resolve(load_config(None), 'paper', {})
    rng = np.random.default_rng(2)
    samples = [(role, 10**9 + k * 10**6, rng.normal(size=2), rng.normal(size=2))
               for k in range(200) for role in ('slave', 'master')]

    def feed(warm: bool) -> list[tuple[str, bytes, int]]:
        scene = scene_for_rig(rig, torques=('d',))
        if warm:
            scene.warm_up()
        out = scene.static_messages(10**9)
        for role, stamp, q, qd in samples:
            out += scene.on_state(role, stamp, q, qd)
            if role == 'slave':
                out += scene.on_torque('d', stamp, q)
        return out
    cold, warm = feed(False), feed(True)
    assert len(cold) > 200 and warm == cold
