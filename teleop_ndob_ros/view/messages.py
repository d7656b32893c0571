"""The CDR bytes of the scene's messages, and a fast reader of the rig's joint states.

``tf2_msgs`` has no Python type support among the installed ROS wheels, so its schema and
serializer come from rosbags' Jazzy typestore; the other types the scene writes use it too
(one serializer). Reading goes through :mod:`teleop_ndob_ros.bag.codec` (the project's one
CDR codec), with the layout of a topic parsed once (:class:`JointStateDecoder`).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from functools import cache
from typing import Any

import numpy as np

from ..bag.codec import CdrTemplate, joint_state_layout, parse_joint_state
from ..bag.msgdefs import MessageDefinition, get_message_definition
from ..core.kinematics import Transform
from ..core.validation import FloatArray

TF_TYPE = 'tf2_msgs/msg/TFMessage'
STRING_TYPE = 'std_msgs/msg/String'
MARKERS_TYPE = 'visualization_msgs/msg/MarkerArray'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
_STAMP = struct.Struct('<iI')
_NS = 1_000_000_000


@cache
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy typestore (it has ``tf2_msgs``)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@cache
def definition(type_name: str) -> MessageDefinition:
    """The schema of ``type_name``: the installed ``.msg`` as rosbag2 stores it, else (for
    ``tf2_msgs``) generated from rosbags' Jazzy typestore, with its RIHS01 type hash."""
    from ..bag.errors import MessageDefinitionError

    try:
        return get_message_definition(type_name)
    except MessageDefinitionError:
        ts = typestore()
        text, _md5 = ts.generate_msgdef(type_name, ros_version=2)
        return MessageDefinition(type_name, 'ros2msg', text, ts.hash_rihs01(type_name))


def _time(stamp_ns: int) -> Any:
    return typestore().types['builtin_interfaces/msg/Time'](
        sec=stamp_ns // _NS, nanosec=stamp_ns % _NS)


def _header(stamp_ns: int, frame: str) -> Any:
    return typestore().types['std_msgs/msg/Header'](stamp=_time(stamp_ns), frame_id=frame)


def serialize(msg: Any) -> bytes:
    """CDR bytes (little endian, header included) of a rosbags message object."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def tf_message(transforms: Iterable[Transform], stamp_ns: int) -> bytes:
    """A serialized ``tf2_msgs/msg/TFMessage``."""
    t = typestore().types
    out = []
    for tr in transforms:
        x, y, z = tr.translation
        qx, qy, qz, qw = tr.rotation
        out.append(t['geometry_msgs/msg/TransformStamped'](
            header=_header(stamp_ns, tr.parent), child_frame_id=tr.child,
            transform=t['geometry_msgs/msg/Transform'](
                translation=t['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
                rotation=t['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw))))
    return serialize(t[TF_TYPE](transforms=out))


def string_message(text: str) -> bytes:
    return serialize(typestore().types[STRING_TYPE](data=text))


def _joint_state_rosbags(stamp_ns: int, names: Sequence[str], position: FloatArray,
                         velocity: FloatArray) -> bytes:
    return serialize(typestore().types[JOINT_STATE_TYPE](
        header=_header(stamp_ns, ''), name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64), effort=np.zeros(0)))


@cache
def _joint_state_template(names: tuple[str, ...]) -> CdrTemplate:
    def build(ns: int, arrays: Sequence[FloatArray]) -> bytes:
        return _joint_state_rosbags(ns, names, arrays[0], arrays[1])
    return CdrTemplate(build, (len(names), len(names)), stamp=True)


def joint_state_message(stamp_ns: int, names: Sequence[str], position: FloatArray,
                        velocity: FloatArray) -> bytes:
    """A serialized ``sensor_msgs/JointState`` (no effort): rosbags' bytes, written into a
    template of the names' layout (:class:`~teleop_ndob_ros.bag.codec.CdrTemplate`), as the
    scene writes one per slave sample (rosbags itself took ~120 us of the recorder's taps
    per sample, a sixth of a core at 1 kHz)."""
    pos = np.asarray(position, dtype='<f8').reshape(-1)
    vel = np.asarray(velocity, dtype='<f8').reshape(-1)
    n = len(names)
    if n == 0 or pos.size != n or vel.size != n:
        return _joint_state_rosbags(stamp_ns, names, pos, vel)
    tpl = _joint_state_template(tuple(names))
    buf = bytearray(tpl.template)
    assert tpl.stamp_offset is not None
    _STAMP.pack_into(buf, tpl.stamp_offset, stamp_ns // _NS, stamp_ns % _NS)
    (p, _), (v, _) = tpl.arrays
    buf[p:p + 8 * n] = pos.tobytes()
    buf[v:v + 8 * n] = vel.tobytes()
    return bytes(buf)


def _arrow(stamp_ns: int, frame: str, ns: str, ident: int, end: FloatArray,
           rgba: tuple[float, float, float, float], shaft_m: float) -> Any:
    t = typestore().types
    p = t['geometry_msgs/msg/Point']
    return t['visualization_msgs/msg/Marker'](
        header=_header(stamp_ns, frame), ns=ns, id=ident, type=0, action=0,
        pose=t['geometry_msgs/msg/Pose'](position=p(x=0.0, y=0.0, z=0.0),
                                         orientation=t['geometry_msgs/msg/Quaternion'](
                                             x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=t['geometry_msgs/msg/Vector3'](x=shaft_m, y=2 * shaft_m, z=0.0),
        color=t['std_msgs/msg/ColorRGBA'](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=t['builtin_interfaces/msg/Duration'](sec=0, nanosec=0), frame_locked=True,
        points=[p(x=0.0, y=0.0, z=0.0), p(x=float(end[0]), y=float(end[1]), z=float(end[2]))],
        colors=[], texture_resource='',
        texture=t['sensor_msgs/msg/CompressedImage'](
            header=_header(0, ''), format='', data=np.zeros(0, dtype=np.uint8)),
        uv_coordinates=[], text='', mesh_resource='',
        mesh_file=t['visualization_msgs/msg/MeshFile'](filename='',
                                                       data=np.zeros(0, dtype=np.uint8)),
        mesh_use_embedded_materials=False)


def joint_state_arrays(data: bytes) -> tuple[int, FloatArray, FloatArray, FloatArray]:
    """``(stamp_ns, position, velocity, effort)`` of a raw ``sensor_msgs/JointState``.

    :raises ValueError: if the bytes are not one.
    """
    return JointStateDecoder()(data)


def stamp_of(data: bytes) -> int:
    """The header stamp of a raw stamped message (bytes 4..12), ns."""
    sec, nsec = _STAMP.unpack_from(data, 4)
    return int(sec * _NS + nsec)


class JointStateDecoder:
    """:func:`joint_state_arrays` for one topic, parsing the layout only when it changes.

    A topic's messages share their layout (names, counts); the key that proves it is every
    byte before the first float but the frame id's text (its length, the names, the first
    count) and the other two counts. The frame id's text is left out because the rig's
    messages carry their authentication tag there (``nodes/auth.py``): a new text in every
    message, of the same length, which moves nothing. With it in the key, every message of
    a tagged topic parsed its layout anew. A message the layout parser refuses (big
    endian, trailing bytes from the middleware) goes through
    :func:`~teleop_ndob_ros.bag.codec.parse_joint_state`.
    """

    def __init__(self) -> None:
        self._layout: Any = None
        self._key = b''
        self._counts: tuple[int, ...] = ()
        self._frame = (12, 0)  # (offset, length) of the frame id's text

    def _key_of(self, data: bytes, first: int) -> bytes:
        off, n = self._frame
        return (data[12:off] + data[off + n:first]
                + b''.join(data[c:c + 4] for c in self._counts))

    def __call__(self, data: bytes) -> tuple[int, FloatArray, FloatArray, FloatArray]:
        lay = self._layout
        if lay is None or len(data) != lay.length or \
                self._key_of(data, lay.arrays[0][0]) != self._key:
            try:
                lay = joint_state_layout(data)
            except Exception:  # _BadCdrError: not the columnar layout
                try:
                    m = parse_joint_state(data)
                except Exception as exc:
                    raise ValueError(
                        f'not a sensor_msgs/JointState ({len(data)} bytes): {exc}') from None
                return m.stamp_ns, m.position, m.velocity, m.effort
            counts = []
            for off, n in lay.arrays[:2]:  # the next count: after this array, 4-aligned
                end = off + 8 * n
                counts.append(end + (-(end - 4)) % 4)
            self._layout, self._counts = lay, tuple(counts)
            self._frame = lay.free[0]
            self._key = self._key_of(data, lay.arrays[0][0])
        (p, np_), (v, nv), (e, ne) = lay.arrays
        return (stamp_of(data), np.frombuffer(data, '<f8', np_, p),
                np.frombuffer(data, '<f8', nv, v), np.frombuffer(data, '<f8', ne, e))
