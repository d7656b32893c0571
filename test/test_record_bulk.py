"""The bulk paths (:mod:`teleop_ndob_ros.bag.bulk`) against mcap's own per-message one:
the same SimResult written through ``record_result``'s bulk path and message by message
through mcap's ``Writer.add_message`` gives the same bag, read by mcap's readers (with the
summary and the index, and by a summary-less scan), by rosbags' AnyReader, by
``teleop-ndob info`` and ``metrics``; :meth:`BagWriter.write`'s chunks, written at once
(``pending_block``), are the bytes mcap's ``add_message`` writes; and the records built by
hand are the ones mcap's own ``Message.write`` builds."""

from __future__ import annotations

import io
import itertools
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import breakup_chunk
from rosbags.highlevel import AnyReader

from teleop_ndob_ros import cli
from teleop_ndob_ros.analysis import record
from teleop_ndob_ros.analysis.record import record_result
from teleop_ndob_ros.bag import BagReader, BagWriteError, BagWriter
from teleop_ndob_ros.bag import bulk as bulk_mod
from teleop_ndob_ros.bag import writer as writer_mod
from teleop_ndob_ros.bag.bulk import MESSAGE_HEADER, sampled_block
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.simulation import SimResult, simulate_discrete
from teleop_ndob_ros.params import RigParams
from teleop_ndob_ros.scenario import loop_setup

#: (scenario, overrides): the paper's 2 joints, the observer-set topics, a 6-joint URDF arm.
CASES = {
    'paper': ('paper', {'common': {'duration_s': 3.0, 't_from_s': 1.0}}),
    'paper_both': ('paper', {'common': {'duration_s': 2.0, 't_from_s': 1.0},
                             'ndob': {'observer': 'both'}}),
    'ur5_payload': ('ur5_payload', {'common': {'duration_s': 1.5, 't_from_s': 0.5}}),
}

Row = tuple[str, int, int, int, bytes]  # topic, log time, publish time, sequence, data


@pytest.fixture
def mcap_per_message(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every chunk through mcap's own ``Writer.add_message``: the reference."""
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)


@pytest.fixture
def no_wall_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """The per-message path also closes a chunk after ``chunk_interval_s`` of wall time;
    freeze its clock so that the reference does not depend on the machine's speed."""
    monkeypatch.setattr(writer_mod, 'time', types.SimpleNamespace(monotonic=lambda: 0.0))


def _run(case: str) -> tuple[str, RigParams, SimResult]:
    scenario, overrides = CASES[case]
    rig = load_rig(None, scenario, overrides)
    return scenario, rig, simulate_discrete(loop_setup(rig))


@pytest.fixture(scope='module', params=list(CASES))
def bags(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
         ) -> tuple[Path, Path]:
    """(bulk bag, per-message bag) of one run, each a directory named ``bag``."""
    scenario, rig, res = _run(request.param)
    root = tmp_path_factory.mktemp(request.param)
    calls = {'chunks': 0, 'writes': 0}
    add_chunk, write = bulk_mod.add_chunk, BagWriter.write

    def counting_chunk(*a: Any, **k: Any) -> None:
        calls['chunks'] += 1
        add_chunk(*a, **k)

    def counting_write(self: BagWriter, *a: Any, **k: Any) -> None:
        calls['writes'] += 1
        write(self, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer_mod, 'time', types.SimpleNamespace(monotonic=lambda: 0.0))
        mp.setattr(writer_mod, 'add_chunk', counting_chunk)
        mp.setattr(BagWriter, 'write', counting_write)
        fast = record_result(res, rig, root / 'bulk' / 'bag', scenario=scenario, argv=['x'])
        assert calls['writes'] == 0 and calls['chunks'] > 3, f'no bulk path: {calls}'
        mp.setattr(writer_mod, 'chunk_internals', lambda _w: None)  # mcap's add_message
        slow = record_result(res, rig, root / 'per_message' / 'bag', scenario=scenario,
                             argv=['x'], bulk=False)
        assert calls['writes'] > 0
    return fast, slow


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


def _rows(messages: Any) -> list[Row]:
    return [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
            for _, ch, m in messages]


def _indexed(bag: Path, **kw: Any) -> list[Row]:
    with open(_mcap(bag), 'rb') as f:
        return _rows(SeekingReader(f, validate_crcs=True).iter_messages(**kw))


def _scanned(bag: Path) -> list[Row]:
    with open(_mcap(bag), 'rb') as f:
        return _rows(NonSeekingReader(f, validate_crcs=True).iter_messages(
            log_time_order=False))


def test_bulk_bag_is_the_per_message_bag_byte_for_byte(bags: tuple[Path, Path]) -> None:
    fast, slow = bags
    assert _mcap(fast).read_bytes() == _mcap(slow).read_bytes()
    assert (fast / 'metadata.yaml').read_text() == (slow / 'metadata.yaml').read_text()


def test_mcap_readers_see_the_same_messages_in_the_same_order(bags: tuple[Path, Path]
                                                             ) -> None:
    fast, slow = bags
    scanned = _scanned(slow)
    assert len(scanned) > 10_000
    assert _scanned(fast) == scanned  # no summary: the data section in file order
    assert _indexed(fast, log_time_order=False) == scanned  # chunk indexes, file order
    assert _indexed(fast) == _indexed(slow)  # log-time order (ties: file order)
    topics = sorted({r[0] for r in scanned})
    for topic in topics:  # the chunks a topic is in, from the chunk indexes' message indexes
        assert _indexed(fast, topics=[topic]) == [r for r in scanned if r[0] == topic]


def test_rosbags_anyreader_sees_the_same_messages(bags: tuple[Path, Path]) -> None:
    def read(bag: Path) -> list[tuple[str, int, bytes]]:
        with AnyReader([bag]) as reader:
            return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]

    fast, slow = bags
    got = read(fast)
    assert got == read(slow)
    assert len({t for t, _, _ in got}) >= 9


def test_summary_and_message_indexes_agree(bags: tuple[Path, Path]) -> None:
    """Statistics and Chunk Indexes equal; every Message Index entry of the bulk bag points
    at a message of its channel and log time, and together they cover every message once."""
    fast, slow = bags
    with open(_mcap(fast), 'rb') as f, open(_mcap(slow), 'rb') as g:
        s_fast, s_slow = SeekingReader(f).get_summary(), SeekingReader(g).get_summary()
        assert s_fast is not None and s_slow is not None
        assert s_fast.statistics == s_slow.statistics
        assert s_fast.chunk_indexes == s_slow.chunk_indexes
        assert s_fast.statistics is not None
        assert s_fast.statistics.chunk_count == len(s_fast.chunk_indexes) > 3
        data = _mcap(fast).read_bytes()
        seen = 0
        for ci in s_fast.chunk_indexes:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[ci.chunk_start_offset + 9:])))
            messages = [r for r in breakup_chunk(chunk, validate_crc=True)
                        if isinstance(r, Message)]
            assert ci.message_start_time == min(m.log_time for m in messages)
            assert ci.message_end_time == max(m.log_time for m in messages)
            assert set(ci.message_index_offsets) == {m.channel_id for m in messages}
            raw = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size)
            for cid, offset in ci.message_index_offsets.items():
                index = MessageIndex.read(ReadDataStream(io.BytesIO(data[offset + 9:])))
                assert index.channel_id == cid
                for log_time, at in index.records:
                    assert raw[at] == 0x05  # a Message record starts there
                    m = Message.read(ReadDataStream(io.BytesIO(raw[at + 9:])),
                                     int.from_bytes(raw[at + 1:at + 9], 'little'))
                    assert (m.channel_id, m.log_time) == (cid, log_time)
                seen += len(index.records)
        assert seen == s_fast.statistics.message_count


@pytest.mark.parametrize('command', [['info'], ['metrics', '--json']])
def test_info_and_metrics_are_equal(bags: tuple[Path, Path], command: list[str],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = []
    for bag in bags:
        assert cli.main([*command, str(bag)]) == 0
        out.append(capsys.readouterr().out.replace(str(bag.parent), 'DIR'))
    assert out[0] == out[1]
    assert len(out[0]) > 200


def test_payloads_of_varying_size_go_message_by_message(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_wall_clock: None) -> None:
    """One topic whose messages are not all one size: the per-message path, same bag."""
    scenario, rig, res = _run('paper')
    payloads = record.sample_payloads

    def ragged(*args: Any, **kwargs: Any) -> Any:
        out = payloads(*args, **kwargs)
        topic, rows = out[1]
        out[1] = (topic, [r + b'\0' * (k % 2) for k, r in enumerate(record._as_bytes(rows))])
        return out

    monkeypatch.setattr(record, 'sample_payloads', ragged)
    assert record.fixed_rows(ragged(res, rig)[1][1]) is None
    blocks = []
    monkeypatch.setattr(BagWriter, 'write_records', lambda *a: blocks.append(a))
    a = record_result(res, rig, tmp_path / 'a' / 'bag', scenario=scenario)
    assert blocks == []
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)
    b = record_result(res, rig, tmp_path / 'b' / 'bag', scenario=scenario, bulk=False)
    assert _mcap(a).read_bytes() == _mcap(b).read_bytes()
    assert any(len(r[4]) % 2 for r in _scanned(a))


def _message_bytes(cid: int, seq: int, log: int, pub: int, data: bytes) -> bytes:
    rb = RecordBuilder()
    Message(channel_id=cid, log_time=log, data=data, publish_time=pub, sequence=seq).write(rb)
    return bytes(rb.end())  # type: ignore[no-untyped-call]


def test_sampled_block_builds_what_mcap_message_write_builds() -> None:
    """Records, offsets and order against mcap's own ``Message.write``, message by message,
    with extras of several sizes, two at one sample and one after the last sample."""
    rng = np.random.default_rng(7)
    n = 50
    log = np.arange(n, dtype=np.int64) * 1_000_003 + 5
    pub = log + 7
    seq = np.arange(n) + 2**32 - 3  # wraps like BagWriter.write's sequence & 0xFFFFFFFF
    rows = [(3, rng.integers(0, 256, (n, 12), dtype=np.uint8)),
            (1, rng.integers(0, 256, (n, 0), dtype=np.uint8)),
            (2, rng.integers(0, 256, (n, 37), dtype=np.uint8))]
    extras = [(10, 9, b'late'), (0, 8, b'\x01' * 33), (10, 8, b'x'), (n - 1, 9, b'end!!')]
    block = sampled_block(log, pub, seq, rows, extras)
    want: list[bytes] = []
    meta = []
    for k in range(n):
        items = [(cid, buf[k].tobytes()) for cid, buf in rows]
        items += [(cid, d) for kk, cid, d in sorted(extras, key=lambda e: e[0]) if kk == k]
        for cid, d in items:
            want.append(_message_bytes(cid, int(seq[k]) & 0xFFFFFFFF, int(log[k]),
                                       int(pub[k]), d))
            meta.append((cid, int(log[k]), int(pub[k]), int(seq[k]) & 0xFFFFFFFF, d))
    assert block.records.tobytes() == b''.join(want)
    assert np.diff(block.starts).tolist() == [len(w) for w in want]
    got = [(int(block.channel_id[i]), int(block.log_time[i]), int(block.publish_time[i]),
            int(block.sequence[i]), block.data(i)) for i in range(len(block))]
    assert got == meta
    assert MESSAGE_HEADER.itemsize == 31


def test_write_records_out_of_order_or_without_internals_is_write_by_write(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_wall_clock: None) -> None:
    """A block not in log-time order is sorted as :meth:`BagWriter.write` sorts a chunk; an
    mcap Writer without the chunk builder takes it message by message. Same file both."""
    n = 3000
    log = (np.arange(n, dtype=np.int64) * 997) % 5000 * 1_000 + 10**9  # not monotonic
    payload = np.frombuffer(np.arange(n * 4, dtype='<u4').tobytes(), np.uint8).reshape(n, 16)

    def bag(name: str, how: str) -> Path:
        with BagWriter(tmp_path / name / 'bag') as w:
            cid = w.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
            block = sampled_block(log, log, np.arange(n), [(cid, payload)])
            if how == 'write':
                for k in range(n):
                    w.write(cid, payload[k].tobytes(), int(log[k]), int(log[k]), sequence=k)
            else:
                w.write_records(block)
        return tmp_path / name / 'bag'

    live = _mcap(bag('live', 'write')).read_bytes()
    assert _mcap(bag('unsorted', 'block')).read_bytes() == live
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)
    assert _mcap(bag('ref', 'write')).read_bytes() == live
    sorted_log = np.sort(log)
    with BagWriter(tmp_path / 'noint' / 'bag') as w:
        cid = w.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
        w.write_records(sampled_block(sorted_log, sorted_log, np.arange(n), [(cid, payload)]))
    rows = _scanned(tmp_path / 'noint' / 'bag')
    assert [r[1] for r in rows] == sorted_log.tolist()
    assert [r[4] for r in rows] == [payload[k].tobytes() for k in range(n)]


def test_write_records_rejects_an_unknown_channel(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as w:
        w.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
        block = sampled_block(np.arange(3), np.arange(3), np.arange(3),
                              [(7, np.zeros((3, 8), np.uint8))])
        with pytest.raises(BagWriteError, match=r'unknown channel id\(s\) \[7\]'):
            w.write_records(block)


@pytest.mark.parametrize('chunk_size', [47, 53, 74, 94, 106, 141, 212, 329, 330, 1000, 1601])
def test_chunks_are_cut_where_write_cuts_them(tmp_path: Path, chunk_size: int,
                                              monkeypatch: pytest.MonkeyPatch,
                                              no_wall_clock: None) -> None:
    """Small chunks around the sizes where a record or a payload ends exactly on
    ``chunk_size`` (records of 47 and 36 bytes, payloads of 16 and 5, 53 bytes every 3
    samples): the same file."""
    n = 40
    log = np.arange(n, dtype=np.int64) * 1000
    payload = np.frombuffer(np.arange(n * 4, dtype='<u4').tobytes(), np.uint8).reshape(n, 16)
    extras = [(k, 2, b'abcde') for k in range(0, n, 3)]

    def bag(name: str, bulk: bool) -> bytes:
        with BagWriter(tmp_path / name / 'bag', chunk_size=chunk_size) as w:
            a = w.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
            b = w.add_topic('/b', 'std_msgs/msg/Float64MultiArray')
            assert (a, b) == (1, 2)
            if bulk:
                w.write_records(sampled_block(log, log, np.arange(n), [(a, payload)], extras))
            else:
                for k in range(n):
                    w.write(a, payload[k].tobytes(), int(log[k]), int(log[k]), sequence=k)
                    for kk, cid, data in extras:
                        if kk == k:
                            w.write(cid, data, int(log[k]), int(log[k]), sequence=k)
        return _mcap(tmp_path / name / 'bag').read_bytes()

    live = bag('write', False)
    assert bag('bulk', True) == live
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)
    assert bag('mcap', False) == live


def test_sampled_block_rejects_ragged_rows_and_extras_outside_the_run() -> None:
    t = np.arange(4, dtype=np.int64)
    with pytest.raises(ValueError, match=r'payloads of channel 1: expected \(4, L\) bytes'):
        sampled_block(t, t, t, [(1, np.zeros((3, 8), np.uint8))])
    with pytest.raises(ValueError, match=r'extras after samples \[4\]: expected sample'):
        sampled_block(t, t, t, [(1, np.zeros((4, 8), np.uint8))], [(4, 1, b'x')])


@pytest.mark.parametrize('chunk_size', [64, 997, 4096, 1 << 20])
def test_live_chunks_are_the_bytes_mcap_add_message_writes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chunk_size: int) -> None:
    """What the recorder writes: :meth:`BagWriter.write` one message at a time, payloads of
    0-299 bytes on three channels, log times out of order (each chunk is sorted), chunks
    closed on size and on a (fake) wall-clock interval. Closed at once through
    ``pending_block``, the file is byte for byte the one mcap's ``add_message`` writes."""
    rng = np.random.default_rng(11)
    n = 3000
    sizes = rng.integers(0, 300, n)
    data = [rng.integers(0, 256, int(k), dtype=np.uint8).tobytes() for k in sizes]
    chan = rng.integers(0, 3, n)
    log = rng.integers(0, 10**9, n)
    clock = {'t': 0.0}
    monkeypatch.setattr(writer_mod, 'time', types.SimpleNamespace(monotonic=lambda: clock['t']))

    def bag(name: str) -> bytes:
        clock['t'] = 0.0
        with BagWriter(tmp_path / name / 'bag', chunk_size=chunk_size,
                       chunk_interval_s=1.0) as w:
            ids = [w.add_topic(f'/t{i}', 'std_msgs/msg/Float64MultiArray') for i in range(3)]
            for k in range(n):
                clock['t'] += 0.004  # an interval close every 250 messages
                w.write(ids[int(chan[k])], data[k], int(log[k]), int(log[k]) + 7,
                        sequence=2**32 - 5 + k)
        return _mcap(tmp_path / name / 'bag').read_bytes()

    blocks = []
    pending_block = writer_mod.pending_block

    def counted(messages: Any) -> Any:
        blocks.append(len(messages))
        return pending_block(messages)

    monkeypatch.setattr(writer_mod, 'pending_block', counted)
    live = bag('live')
    assert sum(blocks) == n and len(blocks) >= n // 250
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)
    assert bag('mcap') == live
    rows = _scanned(tmp_path / 'live' / 'bag')
    assert sorted(r[4] for r in rows) == sorted(data)


def test_pending_block_builds_what_mcap_message_write_builds() -> None:
    """Records, offsets and columns of ``pending_block`` against mcap's ``Message.write``."""
    from teleop_ndob_ros.bag.bulk import pending_block

    msgs = [(5, 0, 3, b'', 6, 0), (5, 1, 1, b'\x01' * 40, 9, 2**32 - 1),
            (2**63 - 1, 2, 2, bytes(range(256)), 0, 7)]
    block = pending_block(msgs)
    want = [_message_bytes(cid, seq, log, pub, d) for log, _n, cid, d, pub, seq in msgs]
    assert block.records.tobytes() == b''.join(want)
    assert np.diff(block.starts).tolist() == [len(w) for w in want]
    assert [block.data(i) for i in range(3)] == [m[3] for m in msgs]
    assert block.channel_id.tolist() == [3, 1, 2]
    assert block.log_time.tolist() == [5, 5, 2**63 - 1]
    assert block.publish_time.tolist() == [6, 9, 0]
    assert block.sequence.tolist() == [0, 2**32 - 1, 7]


@pytest.mark.parametrize('chunk_size', [64, 997, 4096, 1 << 20])
def test_write_many_is_write_one_at_a_time_byte_for_byte(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chunk_size: int) -> None:
    """The recorder's path, :meth:`BagWriter.write_many` over batches of 1-600 messages,
    against :meth:`BagWriter.write` of each in turn and against mcap's ``add_message``: the
    same file (size closes; the wall-clock close is checked once a batch, below)."""
    rng = np.random.default_rng(12)
    n = 4000
    data = [rng.integers(0, 256, int(k), dtype=np.uint8).tobytes()
            for k in rng.integers(0, 300, n)]
    chan = rng.integers(0, 3, n)
    log = rng.integers(0, 10**9, n)
    cuts = np.cumsum(rng.integers(1, 600, n))
    bounds = [0, *[int(c) for c in cuts if c < n], n]

    def bag(name: str, many: bool) -> bytes:
        with BagWriter(tmp_path / name / 'bag', chunk_size=chunk_size,
                       chunk_interval_s=1e9) as w:
            ids = [w.add_topic(f'/t{i}', 'std_msgs/msg/Float64MultiArray') for i in range(3)]
            items = [(ids[int(chan[k])], data[k], int(log[k]), int(log[k]) + 7,
                      2**32 - 5 + k) for k in range(n)]
            if many:
                for a, b in itertools.pairwise(bounds):
                    w.write_many(items[a:b])
            else:
                for cid, d, lt, pt, seq in items:
                    w.write(cid, d, lt, pt, sequence=seq)
        return _mcap(tmp_path / name / 'bag').read_bytes()

    many = bag('many', True)
    assert many == bag('one', False)
    monkeypatch.setattr(writer_mod, 'chunk_internals', lambda _w: None)
    assert many == bag('mcap', False)


def test_write_many_closes_a_due_chunk_and_names_a_bad_message(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = {'t': 0.0}
    monkeypatch.setattr(writer_mod, 'time', types.SimpleNamespace(monotonic=lambda: clock['t']))
    with BagWriter(tmp_path / 'bag', chunk_interval_s=1.0) as w:
        cid = w.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
        w.write_many([(cid, b'\x00\x01\x00\x00', 5, 5, 1)])
        assert len(w._pending) == 1
        clock['t'] = 1.5  # the open chunk is older than chunk_interval_s
        w.write_many([(cid, b'\x00\x01\x00\x00', 6, 6, 2)])
        assert not w._pending
        with pytest.raises(BagWriteError, match=r'unknown channel id 99'):
            w.write_many([(cid, b'\x00\x01\x00\x00', 7, 7, 3), (99, b'', 8, 8, 4)])
        with pytest.raises(BagWriteError, match=r'negative timestamp \(log -1 ns.* on /a'):
            w.write_many([(cid, b'', -1, 0, 5)])
    with BagReader(tmp_path / 'bag') as r:
        assert r.message_count == 3  # the good message before the unknown channel
