"""Bags we write are rosbag2 Jazzy bags: read back by rosbags and mcap-ros2, field for field."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from _bag_helpers import chunk_order_errors
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from teleop_ndob_ros import cli
from teleop_ndob_ros.bag import (
    BagExistsError,
    BagReader,
    BagReadError,
    BagWriteError,
    BagWriter,
    ColumnarLayoutError,
    QosProfileSpec,
    export_csv,
    get_message_definition,
    read_float64_arrays,
    read_joint_states,
    read_run_record,
)
from teleop_ndob_ros.bag.info import format_info
from teleop_ndob_ros.bag.msgdefs import DELIMITER, find_share_dir

TS = get_typestore(Stores.ROS2_JAZZY)
JS, MA = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'
CLOCK, DIAG = 'rosgraph_msgs/msg/Clock', 'diagnostic_msgs/msg/DiagnosticArray'


def joint_state(t_ns: int, names: list[str], pos: list[float], vel: list[float],
                eff: list[float], frame_id: str = '') -> Any:
    t = TS.types['builtin_interfaces/msg/Time']
    h = TS.types['std_msgs/msg/Header']
    return TS.types[JS](
        header=h(stamp=t(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame_id),
        name=names, position=np.array(pos, dtype=np.float64),
        velocity=np.array(vel, dtype=np.float64), effort=np.array(eff, dtype=np.float64))


def float64_array(data: list[float], labels: tuple[str, ...] = ()) -> Any:
    dim = TS.types['std_msgs/msg/MultiArrayDimension']
    layout = TS.types['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label=lb, size=len(data), stride=len(data)) for lb in labels], data_offset=0)
    return TS.types[MA](layout=layout, data=np.array(data, dtype=np.float64))


def clock(t_ns: int) -> Any:
    t = TS.types['builtin_interfaces/msg/Time']
    return TS.types[CLOCK](clock=t(sec=t_ns // 10**9, nanosec=t_ns % 10**9))


def cdr(msg: Any) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


def write_sample_bag(path: Path, n: int = 50) -> dict[str, list[Any]]:
    """JointState, Float64MultiArray and Clock messages with known content."""
    sent: dict[str, list[Any]] = {'/master/joint_states': [], '/human/force': [], '/clock': []}
    with BagWriter(path, custom_data={'note': 'test'}) as w:
        w.add_topic('/master/joint_states', JS, qos=QosProfileSpec(depth=100))
        w.add_topic('/human/force', MA, qos=QosProfileSpec(depth=100, reliability='best_effort'))
        w.add_topic('/clock', CLOCK, qos=QosProfileSpec(depth=10))
        for k in range(n):
            t = 10**9 + k * 1_000_000
            msgs = {
                '/clock': clock(t),
                '/human/force': float64_array([0.5 * k, -1.25 * k]),
                '/master/joint_states': joint_state(
                    t, ['shoulder', 'elbow'], [0.1 * k, -0.2 * k], [1.0, 2.0 + k], [k, 3.5]),
            }
            for topic, m in msgs.items():
                w.write(topic, cdr(m), t + 17, t)
                sent[topic].append(m)
        w.add_run_record({'command': 'teleop-ndob run --scenario paper',
                          'params': {'rate_hz': 1000.0}, 'version': '0.1.0'})
    return sent


def assert_same_msg(a: Any, b: Any) -> None:
    """Field-for-field equality of two rosbags / mcap-ros2 message objects."""
    fields = getattr(a, '__dataclass_fields__', None) or getattr(a, '__slots__', None)
    if fields is not None and not isinstance(a, str | bytes | np.ndarray | list):
        for f in fields:
            if f == '__msgtype__':
                continue
            assert_same_msg(getattr(a, f), getattr(b, f))
        return
    if isinstance(a, np.ndarray | list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_same_msg(x, y)
        return
    assert a == b


@pytest.fixture
def sample(tmp_path: Path) -> tuple[Path, dict[str, list[Any]]]:
    bag = tmp_path / 'run1'
    return bag, write_sample_bag(bag)


# --- message definitions ---------------------------------------------------------------------

@pytest.mark.parametrize('type_name', [JS, MA, CLOCK, DIAG])
def test_schema_text_is_installed_msg_files_joined_like_rosbag2(type_name: str) -> None:
    d = get_message_definition(type_name)
    assert d.encoding == 'ros2msg'
    pkg, _, name = type_name.split('/')
    share = find_share_dir(pkg).parent
    blocks = d.text.split(f'\n{DELIMITER}\n')
    assert blocks[0] == (share / pkg / 'msg' / f'{name}.msg').read_text()
    seen = []
    for block in blocks[1:]:
        head, body = block.split('\n', 1)
        assert head.startswith('MSG: ')
        dep_pkg, dep_name = head[5:].split('/')
        assert body == (share / dep_pkg / 'msg' / f'{dep_name}.msg').read_text()
        seen.append(head[5:])
    assert len(seen) == len(set(seen))
    # The json's hash, and the text parses to the same fields rosbags knows.
    data = json.loads((share / pkg / 'msg' / f'{name}.json').read_text())
    assert d.type_hash == data['type_hashes'][0]['hash_string']
    assert d.type_hash.startswith('RIHS01_')
    parsed = get_types_from_msg(d.text, type_name)
    assert [f[0] for f in parsed[type_name][1]] == [f[0] for f in TS.fielddefs[type_name][1]]


def test_dependencies_are_depth_first_in_sorted_order() -> None:
    text = get_message_definition(DIAG).text
    heads = [line[5:] for line in text.split('\n') if line.startswith('MSG: ')]
    assert heads == ['diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
                     'std_msgs/Header', 'builtin_interfaces/Time']
    assert [h[5:] for h in get_message_definition(JS).text.split('\n')
            if h.startswith('MSG: ')] == ['std_msgs/Header', 'builtin_interfaces/Time']


def test_unknown_type_is_a_clear_error() -> None:
    from teleop_ndob_ros.bag import MessageDefinitionError

    with pytest.raises(MessageDefinitionError, match='std_msgs/msg/NoSuchType is not installed'):
        get_message_definition('std_msgs/msg/NoSuchType')
    with pytest.raises(MessageDefinitionError, match='invalid ROS type name'):
        get_message_definition('JointState')


# --- what other readers see ------------------------------------------------------------------

def test_rosbags_reads_every_field(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, sent = sample
    got: dict[str, list[Any]] = {k: [] for k in sent}
    with AnyReader([bag], default_typestore=TS) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == {'/master/joint_states': JS, '/human/force': MA, '/clock': CLOCK}
        for conn, t, raw in r.messages():
            got[conn.topic].append(r.deserialize(raw, conn.msgtype))
            assert t % 1_000_000 == 17  # log time = receive time as written
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in r.connections}
    assert qos['/human/force'].reliability.name == 'BEST_EFFORT'
    assert qos['/master/joint_states'].depth == 100
    for topic, msgs in sent.items():
        assert len(got[topic]) == len(msgs) == 50
        for a, b in zip(msgs, got[topic]):
            assert_same_msg(a, b)


def test_mcap_ros2_decodes_every_field(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, sent = sample
    got: dict[str, list[Any]] = {k: [] for k in sent}
    with (bag / 'run1_0.mcap').open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            got[channel.topic].append((message, decoded))
    for k, (message, js) in enumerate(got['/master/joint_states']):
        ref = sent['/master/joint_states'][k]
        assert list(js.name) == ['shoulder', 'elbow']
        assert list(js.position) == list(ref.position)
        assert list(js.velocity) == list(ref.velocity)
        assert list(js.effort) == list(ref.effort)
        assert (js.header.stamp.sec, js.header.stamp.nanosec) == (1, k * 1_000_000)
        assert message.publish_time == 10**9 + k * 1_000_000
        assert message.log_time == message.publish_time + 17
    for k, (_m, fa) in enumerate(got['/human/force']):
        assert list(fa.data) == [0.5 * k, -1.25 * k]
    for k, (_m, c) in enumerate(got['/clock']):
        assert c.clock.sec * 10**9 + c.clock.nanosec == 10**9 + k * 1_000_000


def test_mcap_records_follow_rosbag2_storage_mcap(
        sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, _ = sample
    path = bag / 'run1_0.mcap'
    with path.open('rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert header.library.startswith('teleop_ndob_ros ')
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 150
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg'
        assert schema.data.decode() == get_message_definition(schema.name).text
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        schema_name = summary.schemas[channel.schema_id].name
        assert channel.metadata['topic_type_hash'] == get_message_definition(
            schema_name).type_hash
        # A YAML string (v9 names), as rosbag2_storage::serialize_rclcpp_qos_vector dumps it.
        profiles = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert profiles[0]['history'] == 'keep_last'
        assert profiles[0]['durability'] == 'volatile'
        assert profiles[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    with path.open('rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True, validate_crcs=True).records
                  if isinstance(r, Chunk)]
    assert chunks and all(c.compression == 'zstd' for c in chunks)
    # The rosbag2 record holds the metadata.yaml map (without its root key).
    serialized = yaml.safe_load(metadata['rosbag2']['serialized_metadata'])
    on_disk = yaml.safe_load((bag / 'metadata.yaml').read_text())
    assert serialized == on_disk['rosbag2_bagfile_information']


def test_metadata_yaml_is_version_9(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, _ = sample
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    assert list(doc) == ['rosbag2_bagfile_information']
    info = doc['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['message_count'] == 150
    assert info['starting_time'] == {'nanoseconds_since_epoch': 10**9 + 17}
    assert info['duration'] == {'nanoseconds': 49 * 1_000_000}
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['files'] == [{'path': 'run1_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': 10**9 + 17},
                              'duration': {'nanoseconds': 49 * 1_000_000},
                              'message_count': 150}]
    assert info['custom_data'] == {'note': 'test'}
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    js = topics['/master/joint_states']
    assert js['message_count'] == 50
    assert list(js['topic_metadata']) == ['name', 'type', 'serialization_format',
                                          'offered_qos_profiles', 'type_description_hash']
    assert js['topic_metadata']['type'] == JS
    assert js['topic_metadata']['serialization_format'] == 'cdr'
    assert js['topic_metadata']['type_description_hash'] == get_message_definition(JS).type_hash
    # v9: a YAML list of maps with policy names, no longer a string.
    qos = js['topic_metadata']['offered_qos_profiles']
    assert isinstance(qos, list)
    assert qos[0] == {
        'history': 'keep_last', 'depth': 100, 'reliability': 'reliable',
        'durability': 'volatile', 'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}


def test_empty_custom_data_is_null_like_yaml_cpp(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/clock', CLOCK)
    text = (tmp_path / 'b' / 'metadata.yaml').read_text()
    assert '  custom_data: ~\n' in text
    assert '  compression_format: ""\n' in text


# --- our reader ------------------------------------------------------------------------------

def test_our_reader_lists_and_iterates(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, sent = sample
    for path in (bag, bag / 'run1_0.mcap', bag / 'metadata.yaml'):
        with BagReader(path) as r:
            assert not r.incomplete, r.problems
            assert r.message_count == 150
            assert r.start_ns == 10**9 + 17
            assert r.duration_ns == 49 * 1_000_000
            info = r.topics['/master/joint_states']
            assert (info.type_name, info.message_count) == (JS, 50)
            assert info.rate_hz == pytest.approx(1000.0)
            only = list(r.messages(['master/joint_states']))
            assert len(only) == 50
            for m, ref in zip(only, sent['/master/joint_states']):
                assert m.type_name == JS
                assert m.data == cdr(ref)
                assert_same_msg(r.deserialize(m), ref)
            times = [m.log_time_ns for m in r.messages()]
            assert times == sorted(times) and len(times) == 150


def test_run_record_round_trip(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, _ = sample
    record = read_run_record(bag)
    assert record == {'command': 'teleop-ndob run --scenario paper',
                      'params': '{"rate_hz": 1000.0}', 'version': '0.1.0'}
    assert json.loads(record['params']) == {'rate_hz': 1000.0}
    with BagReader(bag) as r:
        names = [m.name for m in r.metadata_records()]
    assert names == ['teleop_ndob_ros.run', 'rosbag2']


def test_no_run_record_reads_none(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/clock', CLOCK)
        w.add_metadata('other', {'a': 'b'})
    assert read_run_record(tmp_path / 'b') is None


def test_attachment_round_trip(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'b') as w:
        w.add_attachment('robot.urdf', 'application/xml', b'<robot/>', log_time_ns=5)
    with BagReader(tmp_path / 'b') as r:
        (att,) = r.attachments()
    assert (att.name, att.media_type, att.data, att.log_time_ns) == (
        'robot.urdf', 'application/xml', b'<robot/>', 5)


def test_info_has_ros2_bag_info_layout(sample: tuple[Path, dict[str, list[Any]]]) -> None:
    bag, _ = sample
    with BagReader(bag) as r:
        text = format_info(r)
    lines = text.split('\n')
    assert lines[0] == ''
    labels = ['Files:', 'Bag size:', 'Storage id:', 'ROS Distro:', 'Duration:', 'Start:',
              'End:', 'Messages:', 'Topic information:']
    for label, line in zip(labels, lines[1:]):
        assert line.startswith(label)
        assert line[19] != ' ' and line[:19].rstrip() == label  # values start at column 19
    assert 'Files:             run1_0.mcap' in lines
    assert 'Storage id:        mcap' in lines
    assert 'ROS Distro:        jazzy' in lines
    assert 'Messages:          150' in lines
    assert 'Duration:          0.049s' in lines
    assert ('Topic information: Topic: /master/joint_states | Type: sensor_msgs/msg/JointState'
            ' | Count: 50 | Serialization Format: cdr') in lines
    assert ' ' * 19 + ('Topic: /clock | Type: rosgraph_msgs/msg/Clock | Count: 50 | '
                       'Serialization Format: cdr') in lines
    assert any(line.startswith('Measured rate:') and '1000.000 Hz' in line for line in lines)
    assert 'Run record:        command: teleop-ndob run --scenario paper' in lines
    assert 'incomplete' not in text


def test_cmd_info_json_and_errors(sample: tuple[Path, dict[str, list[Any]]], tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:

    bag, _ = sample
    assert cli.main(['info', str(bag), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['message_count'] == 150 and out['incomplete'] is False
    assert cli.main(['info', str(tmp_path / 'nope')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'no such bag' in err


# --- bags written by others ------------------------------------------------------------------

def test_rosbags_mcap_bag_goes_through_our_reader(tmp_path: Path) -> None:
    bag = tmp_path / 'theirs'
    sent = []
    with RosbagsWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/slave/joint_states', JS, typestore=TS)
        conn2 = w.add_connection('/slave/effort_controller/commands', MA, typestore=TS)
        for k in range(30):
            m = joint_state(k * 10**6, ['a', 'b'], [k, 2 * k], [0, 1], [])
            w.write(conn, k * 10**6, cdr(m))
            w.write(conn2, k * 10**6 + 1, cdr(float64_array([k, -k, 0.5])))
            sent.append(m)
    with BagReader(bag) as r:
        assert not r.incomplete, r.problems
        assert r.message_count == 60
        assert r.topics['/slave/joint_states'].message_count == 30
        assert r.ros_distro == 'rosbags'
        got = [r.deserialize(m) for m in r.messages(['/slave/joint_states'])]
        for a, b in zip(sent, got):
            assert_same_msg(a, b)
        t, names, q, _qd, tau = r.joint_states('slave/joint_states')
        assert names == ('a', 'b') and tau.shape == (30, 0)
        np.testing.assert_array_equal(t, np.arange(30) * 10**6)
        np.testing.assert_array_equal(q[:, 1], 2 * np.arange(30))
        t2, data = r.float64_arrays('slave/effort_controller/commands')
        np.testing.assert_array_equal(data[:, 0], np.arange(30))
        np.testing.assert_array_equal(t2, t + 1)
        assert 'Topic information: Topic: /slave/joint_states' in format_info(r)


def test_sqlite3_bag_is_foreign(tmp_path: Path) -> None:
    bag = tmp_path / 'sq'
    with RosbagsWriter(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection('/clock', CLOCK, typestore=TS)
        w.write(conn, 1, cdr(clock(1)))
    with pytest.raises(BagReadError, match="storage 'sqlite3' is not supported"):
        BagReader(bag)
    with pytest.raises(BagReadError, match='sqlite3 storage is not supported'):
        BagReader(next(bag.glob('*.db3')))


def test_foreign_files_are_clear_errors(tmp_path: Path) -> None:
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(os.urandom(1000))
    with pytest.raises(BagReadError, match='not an MCAP file'):
        BagReader(junk)
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    with pytest.raises(BagReadError, match='empty file'):
        BagReader(empty)
    ros1 = tmp_path / 'old.mcap'
    ros1.write_bytes(b'#ROSBAG V2.0\n' + bytes(100))
    with pytest.raises(BagReadError, match='ROS 1 bag'):
        BagReader(ros1)
    json_mcap = tmp_path / 'json.mcap'
    with json_mcap.open('wb') as f:
        mw = McapWriter(f)
        mw.start(profile='', library='test')
        sid = mw.register_schema('x', 'jsonschema', b'{}')
        cid = mw.register_channel('/x', 'json', sid)
        mw.add_message(cid, 1, b'{}', 1)
        mw.finish()
    with pytest.raises(BagReadError, match="MCAP profile is '', expected ros2"):
        BagReader(json_mcap)
    nothing = tmp_path / 'nothing'
    nothing.mkdir()
    with pytest.raises(BagReadError, match='not a bag'):
        BagReader(nothing)


# --- output directory checks -----------------------------------------------------------------

def test_existing_directory_refused_unless_overwrite(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    write_sample_bag(bag, n=2)
    with pytest.raises(BagExistsError, match='already exists'):
        BagWriter(bag)
    with BagWriter(bag, overwrite=True) as w:
        w.add_topic('/clock', CLOCK)
    with BagReader(bag) as r:
        assert r.message_count == 0
    precious = tmp_path / 'precious'
    precious.mkdir()
    (precious / 'thesis.tex').write_text('x')
    with pytest.raises(BagWriteError, match='refusing to delete'):
        BagWriter(precious, overwrite=True)
    assert (precious / 'thesis.tex').exists()


def test_unwritable_place_fails_before_writing(tmp_path: Path) -> None:
    not_a_dir = tmp_path / 'file'
    not_a_dir.write_text('x')
    with pytest.raises(BagWriteError, match='cannot create the parent directory'):
        BagWriter(not_a_dir / 'bag')
    if os.geteuid() == 0:
        # root ignores permission bits; /proc refuses everyone.
        with pytest.raises(BagWriteError, match='cannot create'):
            BagWriter('/proc/teleop_ndob_bag_test')
    else:
        ro = tmp_path / 'ro'
        ro.mkdir(mode=0o500)
        with pytest.raises(BagWriteError, match='Permission denied'):
            BagWriter(ro / 'bag')


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/clock', CLOCK)
        with pytest.raises(BagWriteError, match="topic '/clock' was already added"):
            w.add_topic('/clock', CLOCK)
        with pytest.raises(BagWriteError, match="unknown topic '/nope'"):
            w.write('/nope', b'', 0, 0)
        with pytest.raises(BagWriteError, match='negative timestamp'):
            w.write('/clock', cdr(clock(0)), -1, 0)
        with pytest.raises(BagWriteError, match='must be strings'):
            w.add_metadata('x', {'a': 1})  # type: ignore[dict-item]
        with pytest.raises(BagWriteError, match='reserved'):
            w.add_metadata('rosbag2', {})
    with pytest.raises(BagWriteError, match='is closed'):
        w.write('/clock', cdr(clock(0)), 0, 0)


# --- fast columnar readers == rosbags' deserializer ------------------------------------------

def _rosbags_columns(bag: Path, topic: str) -> list[Any]:
    with AnyReader([bag], default_typestore=TS) as r:
        return [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages()
                if c.topic == topic]


def test_columnar_joint_states_equal_rosbags(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    bag = tmp_path / 'cols'
    with BagWriter(bag, chunk_size=2048) as w:  # many chunks
        w.add_topic('/js', JS)
        w.add_topic('/fa', MA)
        for k in range(400):
            t = 5 * 10**9 + 997 * k
            # frame_id changes in length now and then: same columns, different layout.
            frame = 'base' if k % 7 else 'base_link_long'
            m = joint_state(t - 3, ['j1', 'j2', 'j3'], rng.normal(size=3).tolist(),
                            rng.normal(size=3).tolist(), rng.normal(size=3).tolist(), frame)
            w.write('/js', cdr(m), t, t - 3)
            w.write('/fa', cdr(float64_array(rng.normal(size=4).tolist(), ('x', 'y'))), t, t)
    ref = _rosbags_columns(bag, '/js')
    s = read_joint_states(bag, 'js')
    assert s.names == ('j1', 'j2', 'j3')
    np.testing.assert_array_equal(s.t_ns, [t for t, _ in ref])
    np.testing.assert_array_equal(s.position, [m.position for _, m in ref])
    np.testing.assert_array_equal(s.velocity, [m.velocity for _, m in ref])
    np.testing.assert_array_equal(s.effort, [m.effort for _, m in ref])
    np.testing.assert_array_equal(
        s.stamp_ns, [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in ref])
    np.testing.assert_array_equal(s.publish_time_ns, s.t_ns - 3)
    ref_fa = _rosbags_columns(bag, '/fa')
    t_fa, data = read_float64_arrays(bag, '/fa')
    np.testing.assert_array_equal(t_fa, [t for t, _ in ref_fa])
    np.testing.assert_array_equal(data, [m.data for _, m in ref_fa])
    assert read_float64_arrays(bag, '/fa').labels == ('x', 'y')


def test_columnar_refuses_what_has_no_columns(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    with BagWriter(bag) as w:
        w.add_topic('/js', JS)
        w.add_topic('/clock', CLOCK)
        w.write('/js', cdr(joint_state(1, ['a'], [1.0], [], [])), 1, 1)
        w.write('/js', cdr(joint_state(2, ['b'], [1.0], [], [])), 2, 2)
        w.write('/clock', cdr(clock(1)), 1, 1)
    with pytest.raises(ColumnarLayoutError, match=r'joint names or array sizes change at '
                                                  r'message 1'):
        read_joint_states(bag, '/js')
    with pytest.raises(ColumnarLayoutError, match='is a rosgraph_msgs/msg/Clock, not a'):
        read_joint_states(bag, '/clock')
    with pytest.raises(BagReadError, match="no topic '/nope'"):
        read_joint_states(bag, '/nope')


def test_export_csv_flattens_fields(sample: tuple[Path, dict[str, list[Any]]],
                                    tmp_path: Path) -> None:
    bag, sent = sample
    out = tmp_path / 'csv'
    result = {e.topic: e for e in export_csv(bag, out)}
    js = (out / 'master' / 'joint_states.csv').read_text().splitlines()
    assert js[0] == ('t_s,header.stamp.sec,header.stamp.nanosec,position.shoulder,'
                     'position.elbow,velocity.shoulder,velocity.elbow,effort.shoulder,'
                     'effort.elbow')
    first = js[1].split(',')
    assert first[0] == '1.000000017'
    assert [float(v) for v in js[3].split(',')[3:]] == pytest.approx(
        [0.2, -0.4, 1.0, 4.0, 2.0, 3.5])
    fa = (out / 'human' / 'force.csv').read_text().splitlines()
    assert fa[0] == 't_s,data.0,data.1'
    ck = (out / 'clock.csv').read_text().splitlines()
    assert ck[0] == 't_s,clock.sec,clock.nanosec'
    assert ck[2] == '1.001000017,1,1000000'
    assert result['/master/joint_states'].rows == len(sent['/master/joint_states'])
    with pytest.raises(BagWriteError, match='already exist'):
        export_csv(bag, out)
    export_csv(bag, out, overwrite=True, topics=['/clock'])


def test_metadata_yaml_strings_read_back_and_keep_yaml_cpp_layout(tmp_path: Path) -> None:
    # PyYAML writes metadata.yaml (bag/metadata.py); every awkward custom_data string
    # must read back as itself, and lists stay indented under their key as yaml-cpp does.
    awkward = {'empty': '', 'colon': 'a: b', 'number': '1.5', 'bool': 'yes', 'null': '~',
               'json': '{"lost": [1, 2]}', 'lines': 'one\ntwo', 'quote': "it's \"x\"",
               'unicode': 'é ☃', 'lead': ' x', 'hash': '# not a comment'}
    with BagWriter(tmp_path / 'b', custom_data=awkward) as w:
        w.add_topic('/clock', CLOCK)
    text = (tmp_path / 'b' / 'metadata.yaml').read_text()
    doc = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert doc['custom_data'] == awkward
    assert '  relative_file_paths:\n    - b_0.mcap\n' in text
    assert "'" not in text.replace("it's", '')  # yaml-cpp quotes with "..." only


def test_chunks_are_in_log_time_order_whatever_the_write_order(tmp_path: Path) -> None:
    # A recorder receives /clock k+1 before a late message of sample k; the writer sorts
    # each chunk by log time (ties keep their order), as `mcap doctor
    # --strict-message-order` wants, and the reader gives the same order.
    rng = np.random.default_rng(4)
    times = [int(t) for t in rng.permutation(np.repeat(np.arange(400) * 1_000_000, 2))]
    with BagWriter(tmp_path / 'b', chunk_size=2000) as w:
        w.add_topic('/clock', CLOCK)
        for i, t in enumerate(times):
            w.write('/clock', struct.pack('<4siI', b'\x00\x01\x00\x00', 0, i), t, t)
    assert chunk_order_errors(tmp_path / 'b') == []
    with BagReader(tmp_path / 'b') as r:
        got = [(m.log_time_ns, m.data) for m in r.messages()]
    sent = [(t, struct.pack('<4siI', b'\x00\x01\x00\x00', 0, i)) for i, t in enumerate(times)]
    assert sorted(got, key=lambda m: m[0]) == got and sorted(got) == sorted(sent)


@pytest.mark.parametrize('as_bytes', [False, True], ids=['array', 'bytes'])
def test_byte_rows_equal_a_fancy_index_gather_and_refuse_rows_past_the_end(
        as_bytes: bool) -> None:
    from teleop_ndob_ros.bag.codec import byte_rows

    rng = np.random.default_rng(3)
    buf = rng.integers(0, 256, size=5000, dtype=np.uint8)
    starts = np.sort(rng.integers(0, 5000 - 40, size=300)).astype(np.int64)
    src = buf.tobytes() if as_bytes else buf
    want = buf[starts[:, None] + np.arange(1, 31)]
    np.testing.assert_array_equal(byte_rows(src, starts, 30, first=1), want)
    assert byte_rows(src, starts[:0], 30).shape == (0, 30)
    with pytest.raises(IndexError):
        byte_rows(src, np.array([5000 - 10], dtype=np.int64), 30)
    with pytest.raises(IndexError, match='past a buffer of 5000 bytes'):
        byte_rows(src, starts, 6000)
