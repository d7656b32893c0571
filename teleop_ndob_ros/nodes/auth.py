"""The rig authenticates its own messages: no stranger at the controls (issue 16.6).

Any process on the run's domain can publish on the rig's topics, and rclpy 7.1.6 tells a
subscriber nothing about who sent a message (``MessageInfo`` holds timestamps and sequence
numbers, no publisher GID; the EventsExecutor cannot even deliver it). So the rig's own
publishers tag their messages with a MAC under a per-run key, and the receivers that act on
them (``slave_sim`` on commands, ``ttc`` on the master state, master acceleration,
estimate and slave state, ``ndob`` on the slave state, the coordinator's lockstep count)
accept a message only when its tag is valid and
its stamp is newer than the last one accepted (a recorded message replayed is refused).

**The key.** ``teleop-ndob run`` makes 32 random bytes per run, writes them (hex) to a 0600
file in its temporary directory (:func:`new_key_file`) and adds the file's *path* to the
run's params file (``/**: auth_key_file``), so a node restarted by hand with that params
file uses the same key. The key itself is never a ROS parameter (any process on the domain
can read parameters) and never enters the bag's recorded params (the run record is built
from the resolved config, not from the params file).

**The tag.** Keyed BLAKE2b (:mod:`hashlib`, a MAC by construction; measured at about half
the cost of HMAC-SHA256 here), 128 bits, over the topic name, the sample stamp (int64 ns),
the joint names and the float payload (float64 little endian):

* ``sensor_msgs/JointState``: ``header.frame_id = 'tg1:' + 32 hex digits``;
* ``std_msgs/Float64MultiArray`` (no stamp): ``layout.dim[0].label = 'tg1:' + stamp (20
  digits) + ':' + 32 hex digits`` with ``size = stride = len(data)``. A ros2_control
  ``JointGroupEffortController`` reads only ``data``, so a real driver takes the command
  unchanged.

The tag has a fixed length, so the bag's columnar decoder still reads every message at the
same offsets.

**Without a key** (a node started by hand with no ``auth_key_file``), a node neither tags
nor checks: it accepts any publisher, as before, and says so once at start (a warning) and
in its diagnostics (``auth: off``). A rig node *with* the key rejects that node's untagged
messages. ``run --allow-external-commanders`` keeps the tags but lets the receivers accept
untagged messages too (the coordinator still counts only the rig's own commands).

Longer than 400 lines because the key, the tag, its checks and the nodes' hooks are one
contract: what a publisher tags is what a receiver checks, and a change to one is read
against the other here.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..params import ParamError
from .convert import BadInputError

#: the ROS parameters that carry the run's authentication settings (``/**`` section).
KEY_FILE_PARAM = 'auth_key_file'
ALLOW_EXTERNAL_PARAM = 'allow_external_commanders'
EXEMPT_PARAM = 'auth_exempt_topics'
TAG_PREFIX = 'tg1:'
KEY_BYTES = 32
TAG_BYTES = 16
_STAMP_DIGITS = 20
#: the diagnostics names other publishers of a rejected topic at most this often (s).
NAME_OUTSIDERS_EVERY_S = 2.0
_Q = struct.Struct('<q')
#: joint-name lists whose joined bytes a signer keeps (a rig has a few)
_NAMES_KEEP = 16
_F8 = np.dtype('<f8')


class AuthError(ParamError):
    """The run's key file is missing, unreadable, readable by others or malformed."""


# -- the key ---------------------------------------------------------------------------------
def new_key_file(directory: Path) -> Path:
    """Write a new random key (hex) to ``directory/auth.key``, mode 0600, and return its path.

    :raises FileExistsError: if the file exists (a key is never reused).
    """
    path = Path(directory) / 'auth.key'
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'w') as f:
        f.write(os.urandom(KEY_BYTES).hex() + '\n')
    return path


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The key in ``path``.

    :raises AuthError: naming the file and what is wrong with it.
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise AuthError(f'{KEY_FILE_PARAM} {str(path)!r}: cannot read the key file '
                        f'({exc.strerror})') from None
    if not stat.S_ISREG(st.st_mode):
        raise AuthError(f'{KEY_FILE_PARAM} {str(path)!r}: expected a regular file')
    if st.st_mode & 0o077:
        raise AuthError(f'{KEY_FILE_PARAM} {str(path)!r}: mode {stat.S_IMODE(st.st_mode):o} '
                        f'lets others read the key; expected 600')
    text = Path(path).read_text(encoding='ascii', errors='replace').strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b''
    if len(key) != KEY_BYTES:
        raise AuthError(f'{KEY_FILE_PARAM} {str(path)!r}: expected {2 * KEY_BYTES} hex '
                        f'digits, got {len(text)} characters')
    return key


def add_to_params_file(params_file: Path, *, key_file: Path | None,
                       allow_external: bool = False, exempt: Sequence[str] = ()) -> None:
    """Add the authentication settings to the ``/**`` section of a run's params file."""
    import yaml

    data = yaml.safe_load(params_file.read_text()) or {}
    shared = data.setdefault('/**', {}).setdefault('ros__parameters', {})
    shared[KEY_FILE_PARAM] = '' if key_file is None else str(key_file)
    shared[ALLOW_EXTERNAL_PARAM] = bool(allow_external)
    # an empty list has no ROS type: a placeholder that matches no topic
    shared[EXEMPT_PARAM] = list(exempt) or ['']
    params_file.write_text(yaml.safe_dump(data, sort_keys=False))


# -- tags ------------------------------------------------------------------------------------
#: per key (by its digest), the messages known to carry a valid tag, the latest per topic:
#: the ones this process signed or already checked (see :meth:`Signer.known`)
_KNOWN: dict[bytes, dict[str, bytes]] = {}
_KNOWN_KEYS = 16


class Signer:
    """Computes tags under one key; :meth:`tag` is what publishers and verifiers share.

    The signers of one key in a process (the nodes of a layout ``single`` or ``sides``
    process, and the runner's coordinator) share what they know: the wire bytes of the
    latest message on each topic that one of them tagged or found validly tagged
    (:meth:`remember`). A message received with exactly those bytes (:meth:`known`) carries
    that valid tag, so its check needs no second MAC: the same acceptance, each tag
    computed once per process.
    """

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise AuthError(f'auth key: expected {KEY_BYTES} bytes, got {len(key)}')
        self._key = key
        #: per topic, the keyed hash of ``topic + NUL``, copied for each tag (keying BLAKE2b
        #: costs a compression of its own)
        self._topics: dict[str, Any] = {}
        self._names: dict[tuple[str, ...], bytes] = {}
        known_id = hashlib.blake2b(key, digest_size=16).digest()  # not the key itself
        if known_id not in _KNOWN and len(_KNOWN) >= _KNOWN_KEYS:
            _KNOWN.clear()
        self._known = _KNOWN.setdefault(known_id, {})

    def _base(self, topic: str) -> Any:
        base = hashlib.blake2b(key=self._key, digest_size=TAG_BYTES)
        base.update(topic.encode())
        base.update(b'\0')
        self._topics[topic] = base
        return base

    def tag(self, topic: str, stamp_ns: int, names: Iterable[str], *arrays: Any) -> str:
        """The hex tag of one message: ``topic``, ``stamp_ns``, joint ``names`` (may be
        empty) and float64 ``arrays`` (each its length as int64, then its values, little
        endian)."""
        base = self._topics.get(topic) or self._base(topic)
        names = names if type(names) is tuple else tuple(names)
        joined = self._names.get(names)
        if joined is None:
            if len(self._names) >= _NAMES_KEEP:
                self._names.clear()
            joined = self._names[names] = '\0'.join(names).encode()
        h = base.copy()
        h.update(b''.join([_Q.pack(stamp_ns), joined,
                           *[_Q.pack(len(a)) + (a.tobytes() if a.dtype == _F8
                                                else a.astype(_F8).tobytes())
                             for a in arrays]]))
        return h.hexdigest()

    def frame_id(self, topic: str, stamp_ns: int, names: Sequence[str], *arrays: Any) -> str:
        """``header.frame_id`` of a tagged JointState."""
        return TAG_PREFIX + self.tag(topic, stamp_ns, names, *arrays)

    def label(self, topic: str, stamp_ns: int, data: Any) -> str:
        """``layout.dim[0].label`` of a tagged Float64MultiArray."""
        return (f'{TAG_PREFIX}{stamp_ns:0{_STAMP_DIGITS}d}:'
                f'{self.tag(topic, stamp_ns, (), data)}')

    def remember(self, topic: str, data: bytes) -> None:
        """``data``, a serialized message on ``topic`` that carries a valid tag (this
        process tagged it, or checked it), for :meth:`known`."""
        self._known[topic] = data

    def known(self, topic: str, data: Any) -> bool:
        """Whether the serialized message ``data`` is one :meth:`remember` was told of:
        byte for byte, so it parses to the same message, valid tag included (bytes the
        middleware adds after a message are not part of it, hence the prefix)."""
        k = self._known.get(topic)
        return k is not None and type(data) is bytes and data.startswith(k)


def label_stamp(label: str) -> int | None:
    """The stamp carried in a Float64MultiArray tag label (None if it is not one)."""
    if not label.startswith(TAG_PREFIX):
        return None
    head = label[len(TAG_PREFIX):len(TAG_PREFIX) + _STAMP_DIGITS]
    return int(head) if head.isdigit() else None


def _unauthenticated(topic: str, detail: str) -> BadInputError:
    return BadInputError('auth', 'unauthenticated',
                         f'auth: {detail} on {topic}; expected a message of the rig itself '
                         f'(tagged under the run key)')


class Verifier:
    """Checks the tags of one topic and keeps its replay state.

    :param signer: the run's key, or None (no key: everything is accepted).
    :param topic: the topic name the tags were made for.
    :param required: False lets untagged messages through (``--allow-external-commanders``
        or an exempt topic); a tagged one must still be valid.
    """

    def __init__(self, signer: Signer | None, topic: str, *, required: bool = True) -> None:
        self.signer = signer
        self.topic = topic
        self.required = required and signer is not None
        self.last_ns: int | None = None

    def _check_stamp(self, stamp_ns: int) -> None:
        if self.last_ns is not None and stamp_ns <= self.last_ns:
            raise BadInputError('auth', 'replayed',
                                f'auth: a tagged message on {self.topic} stamped '
                                f'{stamp_ns / 1e9:.9f} s, not after the last accepted one '
                                f'({self.last_ns / 1e9:.9f} s): a replay')

    def check_joint_state(self, msg: Any, data: Any = None) -> bool:
        """Check a parsed JointState (:class:`~.convert.RawJointState`); True if it carried
        a valid tag.

        :param data: the serialized message ``msg`` was parsed from, if at hand: one this
            process tagged or checked already (:meth:`Signer.known`) needs no second MAC.
        :raises BadInputError: ``unauthenticated`` (no or a wrong tag) or ``replayed``.
        """
        signer = self.signer
        if signer is None:
            return False
        if data is None or not signer.known(self.topic, data):
            fid = msg.frame_id
            if not fid.startswith(TAG_PREFIX):
                if self.required:
                    raise _unauthenticated(self.topic, 'an untagged JointState')
                return False
            want = signer.tag(self.topic, msg.stamp_ns, msg.name, msg.position,
                              msg.velocity, msg.effort)
            if not hmac.compare_digest(fid[len(TAG_PREFIX):], want):
                raise _unauthenticated(self.topic, 'a JointState with a wrong tag')
            if data is not None:
                signer.remember(self.topic, data)
        self._check_stamp(msg.stamp_ns)
        return True

    def check_array(self, labels: Sequence[str], data: Any, raw: Any = None) -> int | None:
        """Check a Float64MultiArray's tag label; the stamp it carries (None if untagged
        and that is allowed).

        :param raw: the serialized message ``labels`` and ``data`` were parsed from, if at
            hand (see :meth:`check_joint_state`).
        :raises BadInputError: ``unauthenticated`` (no or a wrong tag) or ``replayed``.
        """
        signer = self.signer
        if signer is None:
            return None
        label = labels[0] if labels else ''
        stamp = label_stamp(label)
        if stamp is None:
            if self.required:
                raise _unauthenticated(self.topic, 'an untagged Float64MultiArray')
            return None
        if raw is None or not signer.known(self.topic, raw):
            want = signer.tag(self.topic, stamp, (), data)
            if not hmac.compare_digest(label[len(TAG_PREFIX) + _STAMP_DIGITS + 1:], want):
                raise _unauthenticated(self.topic, 'a Float64MultiArray with a wrong tag')
            if raw is not None:
                signer.remember(self.topic, raw)
        self._check_stamp(stamp)
        return stamp

    def accept(self, stamp_ns: int | None) -> None:
        """Record the stamp of a tagged message once the whole message was accepted."""
        if stamp_ns is not None:
            self.last_ns = stamp_ns


# -- on a node -------------------------------------------------------------------------------
class NodeAuth:
    """The authentication settings of one node, from its parameters.

    :param node: an rclpy node; declares :data:`KEY_FILE_PARAM`, :data:`ALLOW_EXTERNAL_PARAM`
        and :data:`EXEMPT_PARAM` (read-only).
    :raises AuthError: if ``auth_key_file`` names a file that is not a valid key.
    """

    def __init__(self, node: Any) -> None:
        from rcl_interfaces.msg import ParameterDescriptor

        def declare(name: str, default: Any, description: str) -> Any:
            if not node.has_parameter(name):
                node.declare_parameter(name, default, ParameterDescriptor(
                    name=name, description=description, read_only=True))
            return node.get_parameter(name).value

        path = declare(KEY_FILE_PARAM, '', 'path of the run key file (0600), written by '
                       'teleop-ndob run; empty: no authentication')
        self.allow_external = bool(declare(
            ALLOW_EXTERNAL_PARAM, False,
            'accept untagged messages from publishers outside the rig'))
        self.exempt = {t.lstrip('/') for t in declare(EXEMPT_PARAM, [''], 'topics whose '
                       'untagged messages are accepted (a replayed master)') if t}
        self.key_file = str(path)
        self.signer = Signer(read_key_file(path)) if path else None
        self._node = node
        self._outsiders: dict[str, str] = {}
        self._named_at: dict[str, float] = {}
        log = node.get_logger()
        if self.signer is None:
            log.warning('auth: off (no auth_key_file): messages are not tagged and any '
                        'publisher on the domain is accepted')
        elif self.allow_external:
            log.warning('auth: allow_external_commanders: untagged messages from outside '
                        'the rig are accepted')

    @property
    def mode(self) -> str:
        """``on``, ``open`` (tags checked when present, untagged accepted) or ``off``."""
        if self.signer is None:
            return 'off'
        return 'open' if self.allow_external else 'on'

    def qos(self, topic: Any, *, lockstep: bool) -> Any:
        """The subscription QoS of a checked input (a :class:`~teleop_ndob_ros.topics.Topic`):
        the topic's, but KEEP_ALL in lockstep with a key. The graph is paced (one rig
        message per topic per step), so the queue adds no latency; with KEEP_LAST an
        outsider's messages arriving before the executor took the rig's one displaced it and
        stalled the step (an outsider flooding at 2,000 msg/s stopped a run at step 76 with
        a depth of 16). KEEP_ALL holds every message up to the middleware's resource limit,
        and a flood then only slows the step down while each outsider message is rejected."""
        from rclpy.qos import HistoryPolicy, QoSProfile

        from .qos import sub_qos

        q = sub_qos(topic)
        if not lockstep or self.signer is None:
            return q
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=q.reliability,  # type: ignore[no-untyped-call]
                          durability=q.durability)

    def verifier(self, topic: str) -> Verifier:
        """A :class:`Verifier` for one subscribed topic."""
        required = not self.allow_external and topic not in self.exempt
        return Verifier(self.signer, topic, required=required)

    def name_outsiders(self, topic: str, expected: Sequence[str]) -> None:
        """After a rejection on ``topic``: record the publishers that are not the rig's
        ``expected`` node(s) (name, namespace, GID), at most every
        :data:`NAME_OUTSIDERS_EVERY_S`."""
        now = time.monotonic()
        if now - self._named_at.get(topic, -1e9) < NAME_OUTSIDERS_EVERY_S:
            return
        self._named_at[topic] = now
        found = []
        for info in self._node.get_publishers_info_by_topic(topic):
            if info.node_name in expected:
                continue
            ns = info.node_namespace
            node = ns.rstrip('/') + '/' + info.node_name
            gid = '.'.join(f'{b:02x}' for b in bytes(info.endpoint_gid)[:16])
            found.append(f'{node} (gid {gid})')
        if found:
            self._outsiders[topic] = ', '.join(sorted(found))
            self._node.get_logger().warning(
                f'auth: publishers on {topic} other than {list(expected)}: '
                f'{self._outsiders[topic]}')

    def diagnostic_values(self) -> dict[str, str]:
        out = {'auth': self.mode}
        out.update({f'outsiders.{t}': v for t, v in sorted(self._outsiders.items())})
        return out

    # -- hooks for the nodes' callbacks ----------------------------------------------------
    def check_array(self, v: Verifier, labels: Sequence[str], data: Any,
                    expected: Sequence[str], raw: Any = None) -> int | None:
        """:meth:`Verifier.check_array`, naming the topic's outsiders on a rejection."""
        try:
            return v.check_array(labels, data, raw)
        except BadInputError:
            self.name_outsiders(v.topic, expected)
            raise

    def check_joint_state(self, v: Verifier, msg: Any, expected: Sequence[str],
                          data: Any = None) -> bool:
        """:meth:`Verifier.check_joint_state`, naming the topic's outsiders on a rejection."""
        try:
            return v.check_joint_state(msg, data)
        except BadInputError:
            self.name_outsiders(v.topic, expected)
            raise

    def tag_joint_state(self, topic: str, writer: Any, stamp_ns: int) -> None:
        """Tag the JointState just written by ``writer`` (a :class:`~.convert.JointStateWriter`)
        for ``topic``; nothing without a key."""
        signer = self.signer
        if signer is not None:
            writer.set_frame_id(signer.frame_id(topic, stamp_ns, writer.names,
                                                *writer.arrays()))
            signer.remember(topic, writer.serialized())  # what the publish sends

    def tag_array(self, topic: str, writer: Any, stamp_ns: int) -> None:
        """Tag the Float64MultiArray just written by ``writer`` (a
        :class:`~.convert.Float64ArrayWriter`) as the sample at ``stamp_ns``."""
        signer = self.signer
        if signer is not None:
            writer.set_label(signer.label(topic, stamp_ns, writer.values))
            signer.remember(topic, writer.serialized())  # what the publish sends
