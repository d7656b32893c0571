"""Many messages written as whole MCAP chunks: the bulk path of :meth:`.BagWriter.write_records`.

An offline run is a grid of samples, and every sample holds one message per topic with the
same CDR layout (only the stamp and the float64 values change). Handing its half a million
messages to mcap's ``Writer.add_message`` one by one costs ~8 us each in mcap's Python
(a ``Message`` dataclass, ``ChunkBuilder.add_message``, ``Message.write``, five
``struct.pack`` calls), about 90 % of writing the bag. Here the Message records of all
messages are built at once with numpy (:func:`sampled_block`) and each chunk's worth is
handed to mcap's chunk builder in one piece (:func:`add_chunk`); mcap's Writer then
compresses it, writes the Chunk, its Message Index records and its Chunk Index, and keeps
the Statistics and the summary as it does for ``add_message``.

The recorder's live chunks take the same road: :func:`pending_block` packs the Message
records of one closed chunk of :class:`.BagWriter` (any sizes, any channels) and
:func:`add_chunk` hands them over, cut by :func:`chunk_spans` where ``add_message`` cuts.

The hand-written part is only the byte layout of two records, from the MCAP specification
(https://mcap.dev/spec):

* Message (opcode 0x05): ``u8 opcode, u64 length, u16 channel_id, u32 sequence,
  u64 log_time, u64 publish_time, data`` (:data:`MESSAGE_HEADER`, 31 bytes before the data);
* Message Index (opcode 0x07): ``u8 opcode, u64 length, u16 channel_id, u32 byte length of
  the entries, (u64 log_time, u64 offset in the chunk's records) per message``.

Measured (``scripts/bench_record.py``: CPU seconds of ``record_result``, the per-message
path and this one alternated in one process, 6 pairs, 2-core development machine under load
5-7): the 60 s paper run (540,070 messages) 4.57-5.93 s against 0.40-0.59 s, **9.1-12.6x**
(median 11.5x); ur5_payload 20 s (6 joints, 180,030 messages) 1.72-2.15 s against
0.33-0.51 s, 4.2-5.7x
(what is left is work both paths do: zstd, the payloads' CDR, metadata.yaml and, for a
URDF arm, the master's ``Jᵀ(q) F`` sample by sample).

Chunks are cut where the per-message path cuts them: :class:`.BagWriter` closes its open
chunk once it holds ``chunk_size`` bytes of payload, and mcap's Writer closes a chunk after
the message that takes its records past ``chunk_size`` bytes (:func:`chunk_spans`). For the
same messages the file is therefore byte for byte the one the per-message path writes
(which can also close a chunk on its wall-clock interval; the bulk path never does, it
writes everything at once). ``test/test_record_bulk.py`` checks that.

mcap's Writer has no public way to take a built chunk: :func:`chunk_internals` reaches its
chunk builder and statistics (mcap 1.6.0, pinned in setup.py) and returns ``None`` when they
are not what it expects, and the writer then falls back to ``add_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Message, MessageIndex, Statistics

try:  # a private module of mcap 1.6.0: without it, chunk_internals finds nothing
    from mcap._chunk_builder import ChunkBuilder
except ImportError:  # pragma: no cover
    ChunkBuilder = None  # type: ignore[assignment,misc]

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]

#: A Message record up to its data (packed little-endian, 31 bytes).
MESSAGE_HEADER = np.dtype([('opcode', 'u1'), ('length', '<u8'), ('channel_id', '<u2'),
                           ('sequence', '<u4'), ('log_time', '<u8'), ('publish_time', '<u8')])
_INDEX_HEADER = struct.Struct('<BQHI')
_MESSAGE_PACK = struct.Struct('<BQHIQQ').pack  # the same 31 bytes, one message at a time
_MESSAGE_OPCODE = int(Opcode.MESSAGE)
_MESSAGE_LENGTH = MESSAGE_HEADER.itemsize - 9  # a record's length leaves out opcode, length


@dataclass(frozen=True)
class RecordBlock:
    """Message records in file order, built at once (M messages).

    :ivar records: (S,) uint8, the Message records back to back, opcode to data.
    :ivar starts: (M + 1,) int64, record ``i`` is ``records[starts[i]:starts[i + 1]]``.
    :ivar channel_id: (M,) channel ids.
    :ivar log_time: (M,) int ns, non-decreasing for the bulk path.
    :ivar publish_time: (M,) int ns.
    :ivar sequence: (M,) publisher sequence numbers (uint32).
    """

    records: U8Array = field(repr=False)
    starts: I64Array
    channel_id: npt.NDArray[np.uint16]
    log_time: I64Array
    publish_time: I64Array
    sequence: npt.NDArray[np.uint32]

    def __len__(self) -> int:
        return len(self.channel_id)

    def data(self, i: int) -> bytes:
        """The CDR bytes of message ``i``."""
        return self.records[int(self.starts[i]) + MESSAGE_HEADER.itemsize:
                            int(self.starts[i + 1])].tobytes()


def sampled_block(log_time: I64Array, publish_time: I64Array, sequence: npt.ArrayLike,
                  rows: Sequence[tuple[int, U8Array]],
                  extras: Sequence[tuple[int, int, bytes]] = ()) -> RecordBlock:
    """The Message records of a sampled run: for each sample ``k``, one message per channel
    of ``rows`` in their order, then the ``extras`` of sample ``k`` in theirs.

    Every message of sample ``k`` has ``log_time[k]``, ``publish_time[k]``, ``sequence[k]``.

    :param log_time: (N,) int ns.
    :param publish_time: (N,) int ns.
    :param sequence: (N,) sequence numbers (taken modulo 2**32, as ``BagWriter.write``).
    :param rows: ``(channel_id, payloads)``, payloads (N, L) uint8, row ``k`` the CDR bytes
        of sample ``k`` (L bytes for every sample: one layout per channel).
    :param extras: ``(k, channel_id, data)``: a message of any size after sample ``k``'s.
    :raises ValueError: if a payload array is not (N, L) or an extra's ``k`` is not a sample.
    """
    log = np.asarray(log_time, dtype=np.int64)
    n = len(log)
    seq = (np.asarray(sequence, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint32)
    for cid, buf in rows:
        if buf.ndim != 2 or len(buf) != n:
            msg = f'payloads of channel {cid}: expected ({n}, L) bytes, got {buf.shape}'
            raise ValueError(msg)
    bad = [k for k, _, _ in extras if not 0 <= k < n]
    if bad:
        msg = f'extras after samples {bad[:5]}: expected sample indexes 0 to {n - 1}'
        raise ValueError(msg)
    widths = np.array([MESSAGE_HEADER.itemsize + buf.shape[1] for _, buf in rows], np.int64)
    cols = np.concatenate(([0], np.cumsum(widths)))
    frame = int(cols[-1])  # the bytes of one sample's channel messages

    # the few extra messages (e.g. one diagnostics per second) go through mcap's own record
    extra = sorted(extras, key=lambda e: e[0])
    extra_bytes = [_message_record(cid, int(seq[k]), int(log[k]), int(publish_time[k]), data)
                   for k, cid, data in extra]
    extra_k = np.array([k for k, _, _ in extra], np.int64)
    sizes = np.array([len(r) for r in extra_bytes], np.int64)
    before = np.zeros(n + 1, np.int64)  # extra bytes written before sample k's frame
    np.add.at(before, extra_k + 1, sizes)
    frame_at = np.arange(n, dtype=np.int64) * frame + np.cumsum(before)[:n]
    within = []  # an extra's offset after its sample's frame
    last, acc = -1, 0
    for k, size in zip(extra_k.tolist(), sizes.tolist()):
        acc = 0 if k != last else acc
        within.append(acc)
        acc, last = acc + size, k
    extra_at = frame_at[extra_k] + frame + np.array(within, np.int64)

    records = np.empty(n * frame + int(sizes.sum()), np.uint8)
    for at, rec in zip(extra_at.tolist(), extra_bytes):
        records[at:at + len(rec)] = np.frombuffer(rec, np.uint8)
    n_ch = len(rows)
    head = np.empty((n, n_ch), MESSAGE_HEADER)  # every channel message's header, by sample
    head['opcode'] = Opcode.MESSAGE
    head['length'] = widths[None, :] - 9  # the record's length leaves out opcode and length
    head['channel_id'] = np.array([cid for cid, _ in rows], np.uint16)[None, :]
    head['sequence'] = seq[:, None]
    head['log_time'] = log[:, None]
    head['publish_time'] = np.asarray(publish_time, np.int64)[:, None]
    head_bytes = head.view(np.uint8).reshape(n, n_ch, MESSAGE_HEADER.itemsize)
    cuts = [0, *sorted({k + 1 for k in extra_k.tolist() if k + 1 < n}), n]
    for k0, k1 in pairwise(cuts if rows else []):  # runs of frames with no extra between
        at = int(frame_at[k0])
        parts = [p for c, (_, buf) in enumerate(rows) for p in (head_bytes[k0:k1, c], buf[k0:k1])]
        np.concatenate(parts, axis=1, out=records[at:at + (k1 - k0) * frame].reshape(k1 - k0,
                                                                                     frame))

    starts = (frame_at[:, None] + cols[None, :-1]).reshape(-1)
    channel = np.tile(np.array([cid for cid, _ in rows], np.uint16), n)
    sample = np.repeat(np.arange(n, dtype=np.int64), n_ch)
    if extra:
        at_ = (extra_k + 1) * n_ch
        starts = np.insert(starts, at_, extra_at)
        channel = np.insert(channel, at_, np.array([c for _, c, _ in extra], np.uint16))
        sample = np.insert(sample, at_, extra_k)
    return RecordBlock(
        records=records, starts=np.append(starts, len(records)), channel_id=channel,
        log_time=log[sample], publish_time=np.asarray(publish_time, np.int64)[sample],
        sequence=seq[sample])


def pending_block(messages: Sequence[tuple[int, int, int, bytes, int, int]]) -> RecordBlock:
    """The Message records of ``messages`` in their order: :class:`.BagWriter`'s open chunk,
    ``(log_time, arrival, channel_id, data, publish_time, sequence)`` each, sorted by log
    time, of any sizes and channels (the recorder's live path, where :func:`sampled_block`
    needs a grid of one layout per channel).

    Only the 31-byte header is packed message by message (one ``struct`` call); the rest is
    one join and numpy. Measured (the recorder benchmark's 8 topics, 20,000 messages, quiet
    2-core development machine): 0.26 us a message to build, against 3.0-3.5 us a message
    for mcap's ``Writer.add_message`` on the same messages (``raw_mcap_cpu_us_per_msg``).

    :param messages: at least one; sequences already within 32 bits, times non-negative
        (:meth:`.BagWriter.write` checks both).
    """
    parts: list[bytes] = []
    add = parts.append
    for log, _n, cid, data, pub, seq in messages:
        add(_MESSAGE_PACK(_MESSAGE_OPCODE, _MESSAGE_LENGTH + len(data), cid, seq, log, pub))
        add(data)
    log_t, _arrival, cids, datas, pub_t, seqs = zip(*messages)
    m = len(datas)
    starts = np.zeros(m + 1, np.int64)
    np.cumsum(np.fromiter(map(len, datas), np.int64, m) + MESSAGE_HEADER.itemsize,
              out=starts[1:])
    return RecordBlock(
        records=np.frombuffer(b''.join(parts), np.uint8), starts=starts,
        channel_id=np.array(cids, np.uint16), log_time=np.array(log_t, np.int64),
        publish_time=np.array(pub_t, np.int64), sequence=np.array(seqs, np.uint32))


def _message_record(cid: int, seq: int, log: int, pub: int, data: bytes) -> bytes:
    rb = RecordBuilder()
    Message(channel_id=cid, log_time=log, data=data, publish_time=pub, sequence=seq).write(rb)
    record: bytes = rb.end()  # type: ignore[no-untyped-call]
    return record


def chunk_spans(block: RecordBlock, chunk_size: int, *, open_bytes: int = 0,
                one_open_chunk: bool = False) -> list[tuple[int, int]]:
    """The messages ``[a, b)`` of each chunk, cut as the per-message path cuts them.

    ``BagWriter.write`` closes its open chunk after the message that brings its payload
    bytes to ``chunk_size`` or more; while that chunk is handed to mcap, mcap's Writer closes
    one after the message that brings its record bytes over ``chunk_size``.

    :param open_bytes: bytes already in mcap's open chunk (Schema and Channel records not
        yet written in a chunk).
    :param one_open_chunk: ``block`` is one chunk ``BagWriter.write`` closed (its messages
        sorted by log time, so the payload sums of the order they came in are gone): only
        mcap's cuts.
    """
    rec = block.starts - block.starts[0]  # record bytes before message i
    pay = rec - np.arange(len(rec)) * MESSAGE_HEADER.itemsize
    m = len(block)
    spans: list[tuple[int, int]] = []
    i, held = 0, open_bytes
    while i < m:
        end = m if one_open_chunk else min(
            max(int(np.searchsorted(pay, pay[i] + chunk_size, 'left')), i + 1), m)
        s = i
        while s < end:
            e = int(np.searchsorted(rec, rec[s] + chunk_size - held, 'right'))
            e = min(max(e, s + 1), end)
            spans.append((s, e))
            s, held = e, 0
        i = end
    return spans


class _PackedMessageIndex(MessageIndex):
    """A Message Index record built with numpy; mcap's Writer calls :meth:`write`."""

    def __init__(self, channel_id: int, packed: bytes) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.packed = packed

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.packed)


def chunk_internals(writer: Any) -> tuple[ChunkBuilder, Statistics] | None:
    """mcap's Writer's chunk builder and statistics, or ``None`` if they are not there."""
    if ChunkBuilder is None:
        return None
    builder = getattr(writer, '_Writer__chunk_builder', None)
    stats = getattr(writer, '_Writer__statistics', None)
    if not isinstance(builder, ChunkBuilder) or not isinstance(stats, Statistics):
        return None
    if not all(hasattr(builder, a) for a in ('record_writer', 'message_indices', 'num_messages',
                                             'message_start_time', 'message_end_time')):
        return None
    return builder, stats


def add_chunk(writer: Any, internals: tuple[ChunkBuilder, Statistics], block: RecordBlock,
              a: int, b: int) -> None:
    """Write messages ``[a, b)`` of ``block`` as one chunk through mcap's ``writer``.

    The records go into the writer's open chunk after what it holds (Schema and Channel
    records), with a Message Index per channel in order of first appearance, and the
    statistics as ``add_message`` keeps them; ``writer.flush()`` then writes the chunk.
    """
    builder, stats = internals
    starts = block.starts
    base = builder.count - int(starts[a])  # a record's offset in the chunk's records
    builder.record_writer.write(block.records[int(starts[a]):int(starts[b])].data)
    ch = block.channel_id[a:b]
    log = block.log_time[a:b]
    lo, hi = int(log[0]), int(log[-1])  # the block is in log-time order
    by_channel = np.argsort(ch, kind='stable')  # each channel's messages in chunk order
    entries = np.empty((b - a, 2), '<u8')
    entries[:, 0] = log[by_channel]
    entries[:, 1] = starts[a:b][by_channel] + base
    sorted_ch = ch[by_channel]
    edges = [0, *(np.flatnonzero(sorted_ch[1:] != sorted_ch[:-1]) + 1).tolist(), b - a]
    runs = sorted(pairwise(edges), key=lambda r: int(by_channel[r[0]]))  # first appearance
    for i, j in runs:
        cid, size = int(sorted_ch[i]), (j - i) * 16
        builder.message_indices[cid] = _PackedMessageIndex(
            cid, _INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + size, cid, size) +
            entries[i:j].tobytes())
        stats.channel_message_counts[cid] += j - i
    builder.message_start_time = lo if builder.num_messages == 0 else \
        min(builder.message_start_time, lo)
    builder.message_end_time = max(builder.message_end_time, hi)
    builder.num_messages += b - a
    stats.message_start_time = lo if stats.message_count == 0 else \
        min(stats.message_start_time, lo)
    stats.message_end_time = max(stats.message_end_time, hi)
    stats.message_count += b - a
    writer.flush()
