"""The rig's 3-D messages from its joint states: ``/tf``, ``/tf_static``,
``/robot_description``, the torque arrows and the tracking error. No rclpy.

:class:`Scene` turns samples (arrays) into serialized CDR messages; :class:`SceneFeed` takes
the rig's raw messages (the recorder's taps, a bag, a node's raw subscriptions), feeds the
scene and hands every message to its sinks (a bag, the Foxglove server, ROS publishers).

* ``/tf`` (``tf2_msgs/msg/TFMessage``): each arm's moving joints, throttled to
  ``rate_hz`` of the samples' own stamps (sim time in lockstep), so a lockstep run and its
  bag hold the same transforms however fast it ran;
* ``/tf_static``: the fixed joints and where each arm stands in ``world``;
* ``/robot_description`` (``std_msgs/msg/String``, latched): one URDF with both arms,
  ``master/`` and ``slave/`` prefixes (:func:`~teleop_ndob_ros.core.kinematics.rig_description`);
* ``viewer/torque_markers`` (``visualization_msgs/msg/MarkerArray``, throttled with ``/tf``):
  the injected ``d`` and the estimate ``d̂`` as arrows along each slave joint's axis, drawn
  in the joint's child link, ``arrow_m_per_Nm`` long per N m (right-hand rule);
* ``viewer/tracking_error`` (``sensor_msgs/msg/JointState``, every slave sample):
  ``e = q - q_m`` (20) in ``position``, ``ė`` in ``velocity``, slave joint names.

The messages' bytes: :mod:`.messages`.
"""

from __future__ import annotations

import contextlib
import functools
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..bag.qos import QosProfileSpec
from ..core.grid import period_ns_for
from ..core.kinematics import ArmKinematics, Transform, rig_description, side_by_side
from ..core.validation import FloatArray
from .messages import (
    JOINT_STATE_TYPE,
    MARKERS_TYPE,
    STRING_TYPE,
    TF_TYPE,
    JointStateDecoder,
    _arrow,
    definition,
    joint_state_message,
    serialize,
    stamp_of,
    string_message,
    tf_message,
    typestore,
)

#: the 3-D stream's default rate, Hz of sample time
VIEW_RATE_HZ = 30.0
#: default arrow length per N m of torque, m
ARROW_M_PER_NM = 0.01
ROLES = ('master', 'slave')
#: samples kept to pair the slave with the master (the tracking error)
PAIR_WINDOW = 256


@dataclass(frozen=True)
class ViewTopic:
    """A topic the scene writes: name (absolute), type, latched (transient local), rate."""

    name: str
    type_name: str
    latched: bool = False
    rate_hz: float | None = None


TF = ViewTopic('/tf', TF_TYPE)
TF_STATIC = ViewTopic('/tf_static', TF_TYPE, latched=True)
ROBOT_DESCRIPTION = ViewTopic('/robot_description', STRING_TYPE, latched=True)
TORQUE_MARKERS = ViewTopic('/viewer/torque_markers', MARKERS_TYPE)
TRACKING_ERROR = ViewTopic('/viewer/tracking_error', JOINT_STATE_TYPE)
#: every topic the scene writes
SCENE_TOPICS = (ROBOT_DESCRIPTION, TF_STATIC, TF, TORQUE_MARKERS, TRACKING_ERROR)


class Sink(Protocol):
    """Where the scene's messages go."""

    def add(self, topic: ViewTopic) -> None:
        """Declare a topic before its first message."""
        ...

    def write(self, topic: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        """One serialized (CDR) message; ``log_ns`` receive time, ``pub_ns`` its stamp."""
        ...


#: (namespace, colour, shaft diameter m) of the two arrows: d wide and pale, d̂ thin on top
ARROWS = {'d': ('disturbance', (0.9, 0.2, 0.2, 0.5), 0.03),
          'd_hat': ('estimate', (0.1, 0.7, 0.3, 1.0), 0.015)}


class Scene:
    """The 3-D messages of a master-slave rig.

    :param arms: ``role -> kinematics`` for ``'master'`` and/or ``'slave'``.
    :param slave_joints: the slave's joint names (the tracking error's names).
    :param rate_hz: ``/tf`` and arrows at most this often, Hz of the samples' stamps.
    :param arrow_m_per_Nm: arrow length per N m.
    :param packages: ``package://`` roots for meshes (see :func:`rig_description`).
    :param sample_rate_hz: the rig's rate (advertised for the tracking error).
    :param torques: the arrows to draw, of ``'d'`` (a simulated slave's) and ``'d_hat'``
        (the observer's); each slave sample's arrows wait for all of them.
    """

    def __init__(self, arms: Mapping[str, ArmKinematics], *, slave_joints: Sequence[str] = (),
                 rate_hz: float = VIEW_RATE_HZ, arrow_m_per_Nm: float = ARROW_M_PER_NM,
                 packages: Mapping[str, Path] | None = None,
                 sample_rate_hz: float | None = None,
                 torques: Sequence[str] = ('d', 'd_hat')) -> None:
        self.arms = {r: arms[r] for r in ROLES if r in arms}
        self.prefixes = {r: r + '/' for r in self.arms}
        self.bases = dict(zip(self.arms, side_by_side(list(self.arms.values()))))
        self.description = rig_description(
            [(self.prefixes[r], k, self.bases[r]) for r, k in self.arms.items()],
            packages=packages)
        self.slave_joints = tuple(slave_joints)
        self.sample_rate_hz = sample_rate_hz
        unknown = set(torques) - set(ARROWS)
        if unknown:
            raise ValueError(f'torques {sorted(unknown)}: expected some of {list(ARROWS)}')
        self.torques = tuple(torques)
        self.rate_hz = rate_hz
        self.period_ns = period_ns_for(rate_hz)
        self.arrow_m_per_Nm = arrow_m_per_Nm
        self._next_ns = dict.fromkeys(self.arms, -1)
        # (stamp, q, qd) of recent master samples and of slave samples not yet paired
        self._masters: deque[tuple[int, FloatArray, FloatArray]] = deque(maxlen=PAIR_WINDOW)
        self._slaves: deque[tuple[int, FloatArray, FloatArray]] = deque(maxlen=PAIR_WINDOW)
        self._torques: dict[str, deque[tuple[int, Any]]] = {}
        self._ticks: deque[int] = deque(maxlen=PAIR_WINDOW)  # slave /tf stamps, no arrows yet

    def topics(self) -> tuple[ViewTopic, ...]:
        rates = {TF.name: self.rate_hz, TORQUE_MARKERS.name: self.rate_hz}
        if self.sample_rate_hz is not None:
            rates[TRACKING_ERROR.name] = self.sample_rate_hz
        return tuple(ViewTopic(t.name, t.type_name, t.latched, rates.get(t.name))
                     for t in SCENE_TOPICS)

    def warm_up(self) -> None:
        """Build one message of each type the scene writes, and drop them: rosbags generates
        a type's serializer at its first use (50-330 ms, measured), which in a realtime run
        fell on the first samples (the recorder's taps hold the GIL meanwhile) and lost the
        first periods. The scene's state is left as it was."""
        self.static_messages(0)
        for role, kin in self.arms.items():
            tf_message(self.transforms(role, np.zeros(len(kin.joints))), 0)
        if 'slave' in self.arms:
            n = len(self.arms['slave'].joints)
            self.markers(0, {k: np.zeros(n) for k in self.torques})
            joint_state_message(0, [f'joint{i + 1}' for i in range(n)], np.zeros(n),
                                np.zeros(n))

    def static_messages(self, stamp_ns: int) -> list[tuple[str, bytes, int]]:
        """``/robot_description`` and ``/tf_static``."""
        fixed: list[Transform] = []
        for role, kin in self.arms.items():
            fixed.append(Transform('world', self.prefixes[role] + kin.root, self.bases[role]))
            fixed.extend(t.prefixed(self.prefixes[role]) for t in kin.fixed_transforms())
        return [(ROBOT_DESCRIPTION.name, string_message(self.description), stamp_ns),
                (TF_STATIC.name, tf_message(fixed, stamp_ns), stamp_ns)]

    def transforms(self, role: str, q: FloatArray) -> list[Transform]:
        """``role``'s moving joints at ``q``, prefixed."""
        p = self.prefixes[role]
        return [t.prefixed(p) for t in self.arms[role].transforms(q)]

    def on_torque(self, kind: str, stamp_ns: int, values: FloatArray | Callable[[], FloatArray]
                  ) -> list[tuple[str, bytes, int]]:
        """A ``d`` (``kind='d'``) or ``d̂`` (``'d_hat'``) sample, N m per slave joint, or a
        callable returning them (decoded only if drawn); returns the arrows it completes."""
        if kind not in self.torques:
            return []
        self._torques.setdefault(kind, deque(maxlen=PAIR_WINDOW)).append((stamp_ns, values))
        return self._arrows()

    def _arrows(self) -> list[tuple[str, bytes, int]]:
        # The arrows of a slave /tf stamp s are d(s) and d̂(s) (the latest at or before s),
        # drawn once each expected torque has a sample at or after s (the estimate of
        # sample s comes a step later): the same arrows whatever order the topics arrive in.
        out: list[tuple[str, bytes, int]] = []
        torques = self._torques
        if not self.torques or any(k not in torques for k in self.torques):
            return out
        while self._ticks and all(torques[k][-1][0] >= self._ticks[0] for k in self.torques):
            s = self._ticks.popleft()
            values = {}
            for kind, q in torques.items():
                v = next((x for t, x in reversed(q) if t <= s), None)
                if v is not None:
                    values[kind] = np.asarray(v() if callable(v) else v, dtype=float)
            if values:
                out.append((TORQUE_MARKERS.name, self.markers(s, values), s))
        return out

    def on_state(self, role: str, stamp_ns: int, q: FloatArray, qd: FloatArray
                 ) -> list[tuple[str, bytes, int]]:
        """``(topic, data, stamp)`` for one joint-state sample of ``role``: the tracking
        errors it completes, and at most every ``1 / rate_hz`` of stamp time its ``/tf``
        (and, for the slave, the arrows)."""
        if role == 'master':
            self._masters.append((stamp_ns, q, qd))
        else:
            self._slaves.append((stamp_ns, q, qd))
        out = self._tracking_errors()
        if role not in self.arms or stamp_ns < self._next_ns[role]:
            return out
        self._next_ns[role] = (stamp_ns // self.period_ns + 1) * self.period_ns
        out.append((TF.name, tf_message(self.transforms(role, q), stamp_ns), stamp_ns))
        if role == 'slave':
            self._ticks.append(stamp_ns)
            out.extend(self._arrows())
        return out

    def _tracking_errors(self) -> list[tuple[str, bytes, int]]:
        # e = q - q_m (20) pairs a slave sample with the latest master sample stamped at or
        # before it, once a master sample at or after it has arrived (in lockstep the slave's
        # sample k comes before the master's). The stamp is the slave's.
        out: list[tuple[str, bytes, int]] = []
        masters = self._masters
        while self._slaves and masters and masters[-1][0] >= self._slaves[0][0]:
            t, q, qd = self._slaves.popleft()
            m = next((s for s in reversed(masters) if s[0] <= t), None)
            if m is None or len(m[1]) != len(q):
                continue
            names = self.slave_joints or [f'joint{i + 1}' for i in range(len(q))]
            out.append((TRACKING_ERROR.name,
                        joint_state_message(t, names, q - m[1], qd - m[2]), t))
        return out

    def markers(self, stamp_ns: int, torques: Mapping[str, FloatArray]) -> bytes:
        """The arrows of ``torques`` (``'d'`` and/or ``'d_hat'``, N m) at the slave's joints."""
        kin, p = self.arms['slave'], self.prefixes['slave']
        markers = []
        for kind, values in sorted(torques.items()):
            ns, rgba, shaft = ARROWS[kind]
            for i, (joint, tau) in enumerate(zip(kin.joints, values)):
                end = np.asarray(joint.axis, dtype=float) * (self.arrow_m_per_Nm * float(tau))
                markers.append(_arrow(stamp_ns, p + joint.link, ns, i, end, rgba, shaft))
        return serialize(typestore().types[MARKERS_TYPE](markers=markers))


#: the rig topics the feed reads: (relative topic name, role or torque kind)
STATE_INPUTS = {'master/joint_states': 'master', 'slave/joint_states': 'slave'}
TORQUE_INPUTS = {'slave/disturbance': 'd', 'ndob/disturbance_estimate': 'd_hat'}


class SceneFeed:
    """Raw rig messages in, the scene's messages out to every sink.

    :param scene: the scene.
    :param sinks: where the messages go (each gets :meth:`Sink.add` for every topic first).
    :param sim_time: log times are the samples' stamps (lockstep); else the receive times.
    """

    def __init__(self, scene: Scene, sinks: Sequence[Sink], *, sim_time: bool) -> None:
        self.scene = scene
        self.sinks = list(sinks)
        self.sim_time = sim_time
        self.errors = 0
        self.last_error = ''
        self._static_done = False
        self._decoders = {k: JointStateDecoder() for k in (*ROLES, *ARROWS)}
        for s in self.sinks:
            for t in scene.topics():
                s.add(t)

    def add_sink(self, sink: Sink) -> None:
        """A sink joining late gets the latched messages at once."""
        for t in self.scene.topics():
            sink.add(t)
        self.sinks.append(sink)
        if self._static_done:
            for name, data, stamp in self.scene.static_messages(self._static_ns):
                sink.write(name, data, self._static_ns, stamp)

    def _emit(self, msgs: Iterable[tuple[str, bytes, int]], recv_ns: int) -> None:
        for name, data, stamp in msgs:
            log = stamp if self.sim_time else recv_ns
            for s in list(self.sinks):
                try:
                    s.write(name, data, log, stamp)
                except Exception as exc:  # one sink's failure never starves the others
                    self._count(exc)

    def on_state(self, role: str, data: bytes, recv_ns: int) -> None:
        """A raw joint-state sample of ``role`` (a recorder :data:`Tap`-shaped call)."""
        try:
            stamp, q, qd, _eff = self._decoders[role](data)
            if not self._static_done:
                self._static_done = True
                self._static_ns = stamp if self.sim_time else recv_ns
                self._emit(self.scene.static_messages(stamp), recv_ns)
            self._emit(self.scene.on_state(role, stamp, q, qd), recv_ns)
        except Exception as exc:  # bad input: counted and named, never stops the run
            self._count(exc)

    def on_torque(self, kind: str, data: bytes, recv_ns: int) -> None:
        """A raw ``d`` / ``d̂`` sample (``JointState``, values in ``effort``)."""
        try:
            decode = self._decoders[kind]
            self._emit(self.scene.on_torque(kind, stamp_of(data),
                                            lambda: decode(data)[3]), recv_ns)
        except Exception as exc:
            self._count(exc)

    def _count(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f'{type(exc).__name__}: {exc}'

    def taps(self) -> dict[str, Callable[[bytes, int], None]]:
        """Topic -> callback, for the recorder's taps or raw subscriptions."""
        out: dict[str, Callable[[bytes, int], None]] = {}
        for topic, role in STATE_INPUTS.items():
            out[topic] = functools.partial(self.on_state, role)
        for topic, kind in TORQUE_INPUTS.items():
            out[topic] = functools.partial(self.on_torque, kind)
        return out


class BagSink:
    """The scene into a :class:`~teleop_ndob_ros.bag.BagWriter` (thread-safe)."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer

    def add(self, topic: ViewTopic) -> None:
        from ..bag.errors import BagWriteError

        qos = QosProfileSpec(depth=1 if topic.latched else 100,
                             durability='transient_local' if topic.latched else 'volatile')
        with contextlib.suppress(BagWriteError):  # already there
            self.writer.add_topic(topic.name, topic.type_name, qos=qos,
                                  definition=definition(topic.type_name))

    def write(self, topic: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        self.writer.write(topic, data, log_ns, pub_ns)


def mesh_packages() -> dict[str, Path]:
    """``package://`` roots this machine has: example-robot-data's share directory."""
    import sys

    from ..config_files import EXAMPLE_ROBOTS_DIR

    for entry in sys.path:
        robots = Path(entry) / EXAMPLE_ROBOTS_DIR
        if robots.is_dir():
            return {'example-robot-data': robots.parent}
    return {}


def scene_for_rig(rig: Any, *, rate_hz: float = VIEW_RATE_HZ,
                  arrow_m_per_Nm: float = ARROW_M_PER_NM,
                  torques: Sequence[str] = ('d', 'd_hat')) -> Scene:
    """The scene of a resolved rig (:class:`~teleop_ndob_ros.params.RigParams`): its master
    and slave models (:func:`~teleop_ndob_ros.scenario.rig_models`) drawn side by side."""
    from ..core.kinematics import kinematics_for
    from ..scenario import rig_models

    models = rig_models(rig)
    return Scene({'master': kinematics_for(models['master_sim']),
                  'slave': kinematics_for(models['slave_sim'])},
                 slave_joints=rig.common.joints, rate_hz=rate_hz,
                 arrow_m_per_Nm=arrow_m_per_Nm, packages=mesh_packages(),
                 sample_rate_hz=rig.common.rate_hz, torques=torques)
