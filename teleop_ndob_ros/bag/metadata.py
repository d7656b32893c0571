"""``metadata.yaml`` version 9, as rosbag2 Jazzy writes it.

Layout (``rosbag2_storage/yaml.hpp``, ``convert<BagMetadata>::encode``, keys in this order)::

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds}
      starting_time: {nanoseconds_since_epoch}
      message_count
      topics_with_message_count:
        - topic_metadata: {name, type, serialization_format,
                           offered_qos_profiles (a list of maps in v9), type_description_hash}
          message_count
      compression_format: ""          # MCAP chunk compression is not rosbag2 compression
      compression_mode: ""
      relative_file_paths: [<file>]
      files: [{path, starting_time: {nanoseconds_since_epoch}, duration: {nanoseconds},
               message_count}]
      custom_data: ~                  # an empty map encodes as null
      ros_distro: jazzy

The same map, without the ``rosbag2_bagfile_information`` root, is what
``rosbag2_storage_mcap`` stores as ``serialized_metadata`` in the MCAP metadata record named
``rosbag2``. PyYAML emits the text in yaml-cpp's block style (:class:`_Rosbag2Dumper`), so
a diff against a bag recorded by ``ros2 bag record`` shows only the values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

from .errors import BagReadError
from .qos import QosProfileSpec, parse_qos_profiles, qos_profile_dict

METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
ROOT_KEY = 'rosbag2_bagfile_information'


@dataclass(frozen=True)
class TopicMetadata:
    """One ``topics_with_message_count`` entry.

    :param name: topic name as recorded (absolute).
    :param type_name: ``pkg/msg/Type``.
    :param message_count: messages on the topic.
    :param serialization_format: ``cdr``.
    :param offered_qos_profiles: the publishers' QoS profiles.
    :param type_description_hash: ``RIHS01_...`` or ``''``.
    """

    name: str
    type_name: str
    message_count: int
    serialization_format: str = 'cdr'
    offered_qos_profiles: tuple[QosProfileSpec, ...] = ()
    type_description_hash: str = ''


@dataclass(frozen=True)
class BagMetadata:
    """The content of ``metadata.yaml``; times are int ns.

    :param relative_file_paths: storage files relative to the bag directory.
    :param starting_time_ns: smallest log time, ns since the epoch of the bag's clock.
    :param duration_ns: largest minus smallest log time, ns.
    :param message_count: all messages.
    :param topics: per-topic entries.
    :param storage_identifier: ``mcap``.
    :param version: metadata version (9).
    :param compression_format: rosbag2 file/message compression, ``''`` for none.
    :param compression_mode: ``''``, ``file`` or ``message``.
    :param custom_data: free key/value strings.
    :param ros_distro: ``jazzy``.
    """

    relative_file_paths: tuple[str, ...]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    topics: tuple[TopicMetadata, ...]
    storage_identifier: str = 'mcap'
    version: int = METADATA_VERSION
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: Mapping[str, str] = field(default_factory=dict)
    ros_distro: str = ROS_DISTRO

    def to_dict(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` map in rosbag2's key order."""
        files = [
            {
                'path': p,
                'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
                'duration': {'nanoseconds': self.duration_ns},
                'message_count': self.message_count,
            }
            for p in self.relative_file_paths
        ]
        return {
            'version': self.version,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.type_name,
                        'serialization_format': t.serialization_format,
                        'offered_qos_profiles': [
                            qos_profile_dict(q) for q in t.offered_qos_profiles],
                        'type_description_hash': t.type_description_hash,
                    },
                    'message_count': t.message_count,
                }
                for t in self.topics
            ],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': files,
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def serialized(self) -> str:
        """The ``serialized_metadata`` string of the MCAP ``rosbag2`` record."""
        return dump_yaml(self.to_dict())

    def file_text(self) -> str:
        """The text of ``metadata.yaml``."""
        return dump_yaml({ROOT_KEY: self.to_dict()}) + '\n'


# --- yaml-cpp's style with PyYAML: block style, sequences indented under their key, null as
# ``~``, strings quoted ("...") only where a plain scalar would not read back as the string.

class _Rosbag2Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper in yaml-cpp's ``YAML::Dump`` style (what rosbag2 writes)."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        # yaml-cpp indents a block sequence under its mapping key; PyYAML does not by default.
        super().increase_indent(flow, False)

    def choose_scalar_style(self) -> str:
        style = super().choose_scalar_style()
        return '"' if style == "'" else style


def _represent_none(dumper: yaml.SafeDumper, _value: None) -> yaml.ScalarNode:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    return dumper.represent_scalar('tag:yaml.org,2002:str', value, style='"' if not value
                                   else None)


_Rosbag2Dumper.add_representer(type(None), _represent_none)
_Rosbag2Dumper.add_representer(str, _represent_str)


def dump_yaml(value: Mapping[str, Any]) -> str:
    """Emit ``value`` like yaml-cpp's ``YAML::Dump`` (keys in their order, no trailing
    newline)."""
    text = yaml.dump(value, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2**31 - 1)
    return text.removesuffix('\n')


# --- parsing ---

def _int(d: Mapping[str, Any], key: str, where: str) -> int:
    value = d.get(key)
    if isinstance(value, Mapping):
        inner = value.get('nanoseconds', value.get('nanoseconds_since_epoch'))
        value = inner
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f'{where}: {key!r} must be an integer, got {value!r}'
        raise BagReadError(msg)
    return value


_FAST_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def parse_metadata(text: str, *, source: str) -> BagMetadata:
    """Parse ``metadata.yaml`` text (versions 1..9; v9 QoS lists, older QoS strings).

    :param source: the file name, for error messages.
    :raises BagReadError: if it is not rosbag2 metadata.
    """
    try:
        try:  # libyaml's parser when installed; the pure one again for its messages
            doc = yaml.load(text, Loader=_FAST_LOADER)
        except yaml.YAMLError:
            doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        msg = f'{source}: not valid YAML ({str(exc).splitlines()[0]})'
        raise BagReadError(msg) from None
    if isinstance(doc, Mapping) and ROOT_KEY in doc:
        doc = doc[ROOT_KEY]
    if not isinstance(doc, Mapping) or 'version' not in doc:
        msg = f'{source}: no {ROOT_KEY} map with a version; not rosbag2 metadata'
        raise BagReadError(msg)
    version = _int(doc, 'version', source)
    topics: list[TopicMetadata] = []
    for entry in doc.get('topics_with_message_count') or []:
        tm = entry.get('topic_metadata', {}) if isinstance(entry, Mapping) else {}
        if not isinstance(tm, Mapping) or 'name' not in tm or 'type' not in tm:
            msg = f'{source}: a topics_with_message_count entry has no topic_metadata name/type'
            raise BagReadError(msg)
        qos_data = tm.get('offered_qos_profiles')
        if isinstance(qos_data, str):
            try:
                qos_data = yaml.load(qos_data, Loader=_FAST_LOADER) if qos_data else []
            except yaml.YAMLError:
                qos_data = []
        topics.append(TopicMetadata(
            name=str(tm['name']),
            type_name=str(tm['type']),
            message_count=_int(entry, 'message_count', source),
            serialization_format=str(tm.get('serialization_format', 'cdr')),
            offered_qos_profiles=parse_qos_profiles(qos_data),
            type_description_hash=str(tm.get('type_description_hash') or ''),
        ))
    custom = doc.get('custom_data') or {}
    return BagMetadata(
        relative_file_paths=tuple(str(p) for p in doc.get('relative_file_paths') or []),
        starting_time_ns=_int(doc, 'starting_time', source),
        duration_ns=_int(doc, 'duration', source),
        message_count=_int(doc, 'message_count', source),
        topics=tuple(topics),
        storage_identifier=str(doc.get('storage_identifier', '')),
        version=version,
        compression_format=str(doc.get('compression_format') or ''),
        compression_mode=str(doc.get('compression_mode') or ''),
        custom_data={str(k): str(v) for k, v in custom.items()} if isinstance(
            custom, Mapping) else {},
        ros_distro=str(doc.get('ros_distro') or ''),
    )
