"""MCAP files for :class:`~.reader.BagReader`, on the ``mcap`` library's records.

Every record is parsed by ``mcap.records`` (Header, Footer, Schema, Channel, Chunk, Chunk
Index, Statistics, Metadata, Attachment and their indexes), and chunks are decompressed and
CRC-checked by ``mcap.stream_reader.get_chunk_data_stream``. What stays here is what the
library lacks:

* **recovery**: ``SeekingReader`` and ``NonSeekingReader`` stop at the first bad byte. Here a
  file cut short (a killed recorder, a full disk) is read up to its last complete record,
  and a chunk that fails its CRC, does not decompress or holds corrupt records is lost
  alone, with the reason (:attr:`McapIndex.problem`, :attr:`McapIndex.lost`); that needs the
  record frame (opcode, length) checked against the file before the library parses a record;
* the **summary CRC** (``get_summary`` does not check ``Footer.summary_crc``);
* **message location as numpy arrays**: ``MessageIndex.read`` builds one Python tuple per
  message; the columnar reads take the Message Index records' ``(log_time, offset)`` pairs
  straight from the memory map with ``np.frombuffer``.

Longer than 400 lines because recovery is one walk over one file: the summary path, the linear
scan and the chunk checks share the frame checks and the lost-chunk bookkeeping (788 lines
of hand-written record parsing before the library took it over).
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

from ..userfiles import open_regular
from .codec import byte_rows
from .errors import BagReadError

MAGIC = b'\x89MCAP0\r\n'
_REC = struct.Struct('<BQ')  # a record's frame: opcode, body length
_MSG_HDR = struct.Struct('<HIQQ')  # a Message body's start: channel, sequence, log, publish
_FOOTER_LEN = 9 + 20
#: Decompressed chunks a reader keeps, bytes.
CHUNK_CACHE_BYTES = 256 * 2**20
#: What a record's body failing to parse raises inside ``mcap.records``.
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, EOFError,
                 OverflowError, MemoryError)

I64Array = npt.NDArray[np.int64]
SchemaRecord = Schema
ChannelRecord = Channel
MetadataRecord = Metadata


class _CorruptError(Exception):
    """A record runs past its buffer or does not parse."""


@dataclass(frozen=True)
class AttachmentRecord:
    """An MCAP Attachment.

    :param log_time_ns: time the attachment was recorded.
    :param create_time_ns: time it was created.
    """

    name: str
    media_type: str
    log_time_ns: int
    create_time_ns: int
    data: bytes


@dataclass
class ChunkRef:
    """Where a chunk is and, once known, its messages per channel.

    :param offset: file offset of the Chunk record.
    :param index: channel id -> (log_time_ns, offset in the uncompressed chunk), int64 (n, 2).
    :param loose: True for a pseudo-chunk of top-level (unchunked) Message records; its
        offsets are file offsets.
    :param checked: its index has been verified against its bytes.
    """

    offset: int
    start_ns: int
    end_ns: int
    compression: str
    data_offset: int
    compressed_size: int
    uncompressed_size: int
    index_offsets: dict[int, int] = field(default_factory=dict)
    index: dict[int, I64Array] | None = None
    loose: bool = False
    checked: bool = False


@dataclass(frozen=True)
class LostChunk:
    """A chunk whose messages cannot be read; the chunks around it are read as usual.

    :param offset: file offset of the Chunk record.
    :param start_ns: first log time the chunk (or its index) claims, ns.
    :param end_ns: last log time it claims, ns.
    :param reason: why it is lost.
    :param channel_counts: channel id -> messages lost, from the Message Index records
        (outside the chunk); ``None`` if those are unknown too.
    """

    offset: int
    start_ns: int
    end_ns: int
    reason: str
    channel_counts: dict[int, int] | None = None


@dataclass
class McapIndex:
    """Everything the reader needs to know about one MCAP file.

    :param complete: the file ends with a valid footer and summary.
    :param problem: why it is incomplete (truncation, corrupt chunk), or ``None``.
    :param readable_end: file offset up to which the records were readable.
    """

    path: Path
    size: int
    profile: str
    library: str
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    metadata_offsets: list[int] = field(default_factory=list)
    attachment_offsets: list[int] = field(default_factory=list)
    complete: bool = False
    problem: str | None = None
    readable_end: int = 0
    lost: list[LostChunk] = field(default_factory=list)


def _frame(buf: Any, pos: int, end: int) -> tuple[int, int, int]:
    """-> (opcode, body start, body end) of the record at ``pos``, checked against ``end``."""
    if pos + 9 > end:
        raise _CorruptError(f'file ends inside a record header at offset {pos} ({end} bytes)')
    op, length = _REC.unpack_from(buf, pos)
    if pos + 9 + length > end:
        raise _CorruptError(f'record (opcode 0x{op:02x}) at offset {pos} is cut off: '
                            f'{pos + 9 + length - end} of its {length} bytes are missing')
    return op, pos + 9, pos + 9 + length


_READERS: dict[int, Callable[[ReadDataStream], Any]] = {
    Opcode.HEADER: Header.read, Opcode.FOOTER: Footer.read, Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read, Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.STATISTICS: Statistics.read, Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read, Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
}


def _parse(buf: Any, op: int, body: int, end: int) -> Any:
    """The record ``op`` whose body is ``buf[body:end]``, parsed by ``mcap.records``."""
    stream = ReadDataStream(io.BytesIO(buf[body:end]))
    try:
        if op == Opcode.MESSAGE:
            if end - body < _MSG_HDR.size:
                raise _CorruptError
            return Message.read(stream, end - body)
        reader = _READERS.get(op)
        return None if reader is None else reader(stream)
    except _PARSE_ERRORS:
        raise _CorruptError from None


def _record_at(buf: Any, pos: int, end: int, op: int) -> Any:
    """The record of opcode ``op`` at ``pos``; :class:`_CorruptError` if it is not one."""
    got, body, body_end = _frame(buf, pos, end)
    if got != op:
        raise _CorruptError
    return _parse(buf, op, body, body_end)


class McapFile:
    """An open, memory-mapped MCAP file with its index.

    :raises BagReadError: if the file is missing, not MCAP, or cut inside its header.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cache_bytes = 0
        # A FIFO or a device named *.mcap would block or never end: regular files only.
        fd, size = open_regular(path, error=BagReadError, what='an MCAP file')
        try:
            if size == 0:
                msg = f'{path}: empty file, not an MCAP file'
                raise BagReadError(msg)
            self._mm: Any = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
        except OSError as exc:
            msg = f'{path}: cannot open ({exc.strerror or exc})'
            raise BagReadError(msg) from None
        finally:
            os.close(fd)
        try:
            self.index = _build_index(path, self._mm, size)
        except BagReadError:
            self._mm.close()
            raise

    def close(self) -> None:
        """Release the mapping."""
        self._cache.clear()
        self._mm.close()

    def chunk_bytes(self, chunk: ChunkRef) -> Any:
        """Decompressed records of a chunk (the file itself for a loose pseudo-chunk).

        Recently used chunks are kept (up to :data:`CHUNK_CACHE_BYTES`) so that reading
        several topics one after the other decompresses each chunk once.
        """
        if chunk.loose:
            return self._mm
        data = self._cache.pop(chunk.offset, None)
        if data is None:
            data = _decompress(self.path, self._mm, self.index.size, chunk)
            self._cache_bytes += len(data)
            while self._cache and self._cache_bytes > CHUNK_CACHE_BYTES:
                _k, old = self._cache.popitem(last=False)
                self._cache_bytes -= len(old)
        self._cache[chunk.offset] = data
        return data

    def chunk_index(self, chunk: ChunkRef) -> dict[int, I64Array]:
        """channel -> (log_time, offset) rows of a chunk, from its Message Index records."""
        if chunk.index is None:
            try:
                chunk.index = self._index_records(chunk)
            except _CorruptError:
                chunk.index = self._scan(chunk)
        return chunk.index

    def checked_chunk(self, chunk: ChunkRef) -> tuple[Any, dict[int, I64Array]]:
        """Chunk bytes and an index verified against them.

        Message Index records sit outside the CRC-checked chunk; if one points anywhere but
        at a Message record of its channel, the chunk itself is scanned instead.
        """
        buf = self.chunk_bytes(chunk)
        index = self.chunk_index(chunk)
        if not chunk.loose and not chunk.checked and not _index_matches(buf, index):
            chunk.index = index = self._scan(chunk)
        chunk.checked = True  # the bytes are CRC-checked on every decompression
        return buf, index

    def _scan(self, chunk: ChunkRef) -> dict[int, I64Array]:
        return _scan_chunk(self.chunk_bytes(chunk), self.path, chunk)[0]

    def verify_chunks(self) -> list[LostChunk]:
        """Decompress and check every chunk once; move each one that fails to
        :attr:`McapIndex.lost` (with the reason and, from its Message Index records, the
        messages lost per channel), so that readers see only intact chunks.

        A summary can be valid while a chunk it indexes is corrupt: without this, the bag
        looks healthy until a reader reaches that chunk, and then the whole read fails.
        """
        kept: list[ChunkRef] = []
        for chunk in self.index.chunks:
            try:
                if not chunk.loose:
                    self.checked_chunk(chunk)
            except BagReadError as exc:
                try:
                    counts: dict[int, int] | None = {
                        cid: len(rows) for cid, rows in self._index_records(chunk).items()
                    } if chunk.index_offsets else None
                except _CorruptError:
                    counts = None
                self.index.lost.append(LostChunk(
                    offset=chunk.offset, start_ns=chunk.start_ns, end_ns=chunk.end_ns,
                    reason=str(exc).removeprefix(f'{self.path}: '), channel_counts=counts))
                self._cache.pop(chunk.offset, None)
                continue
            kept.append(chunk)
        self.index.chunks = kept
        return self.index.lost

    def _index_records(self, chunk: ChunkRef) -> dict[int, I64Array]:
        """The chunk's Message Index records as int64 (n, 2) arrays, from the map."""
        if not chunk.index_offsets:
            raise _CorruptError
        out: dict[int, I64Array] = {}
        for cid, off in chunk.index_offsets.items():
            op, body, end = _frame(self._mm, off, self.index.size)
            if op != Opcode.MESSAGE_INDEX or end - body < 6:
                raise _CorruptError
            got, n = struct.unpack_from('<HI', self._mm, body)
            if got != cid or n % 16 or body + 6 + n > end:
                raise _CorruptError
            rows = np.frombuffer(self._mm, dtype='<u8', count=n // 8, offset=body + 6)
            out[cid] = rows.astype(np.int64).reshape(-1, 2)
        return out

    def _records(self, offsets: list[int], op: int, what: str) -> list[Any]:
        out = []
        for off in offsets:
            try:
                out.append(_record_at(self._mm, off, self.index.size, op))
            except _CorruptError:
                msg = f'{self.path}: {what} record at offset {off} is corrupt'
                raise BagReadError(msg) from None
        return out

    def read_metadata(self) -> list[Metadata]:
        """All Metadata records, in file order."""
        return self._records(self.index.metadata_offsets, Opcode.METADATA, 'Metadata')

    def read_attachments(self) -> list[AttachmentRecord]:
        """All Attachment records, in file order."""
        return [AttachmentRecord(a.name, a.media_type, a.log_time, a.create_time, a.data)
                for a in self._records(self.index.attachment_offsets, Opcode.ATTACHMENT,
                                       'Attachment')]


def _decompress(path: Path, mm: Any, size: int, chunk: ChunkRef) -> bytes:
    """A chunk's records, decompressed and CRC-checked by mcap, its header checked against
    its Chunk Index.

    :raises BagReadError: naming the chunk's offset and what is wrong.
    """
    def fail(what: str) -> BagReadError:
        return BagReadError(f'{path}: chunk at offset {chunk.offset} {what}')

    try:
        rec: Chunk = _record_at(mm, chunk.offset, size, Opcode.CHUNK)
    except _CorruptError:
        raise fail('is corrupt (its record does not parse)') from None
    if (rec.compression, len(rec.data), rec.uncompressed_size) != (
            chunk.compression, chunk.compressed_size, chunk.uncompressed_size) or (
            rec.message_start_time, rec.message_end_time) != (chunk.start_ns, chunk.end_ns):
        raise fail('has a corrupt header (it does not match its Chunk Index)')
    try:
        stream, n = get_chunk_data_stream(rec, validate_crc=True)
        data = stream.read(n)
    except CRCValidationError:
        raise fail('fails its CRC check (corrupt data)') from None
    except Exception as exc:  # zstandard / lz4 / an unsupported compression: their own types
        raise fail(f'does not decompress ({exc})') from None
    if len(data) != chunk.uncompressed_size:
        raise fail(f'decompresses to {len(data)} bytes, expected {chunk.uncompressed_size}')
    return data


def _index_matches(buf: Any, index: dict[int, I64Array]) -> bool:
    """Every row points at a Message record of its channel with its log time (all channels
    of the chunk in one gather)."""
    parts = [(cid, rows) for cid, rows in index.items() if len(rows)]
    if not parts:
        return True
    rows = parts[0][1] if len(parts) == 1 else np.concatenate([r for _c, r in parts])
    cids = np.repeat(np.array([c for c, _r in parts], dtype=np.int64),
                     [len(r) for _c, r in parts])
    offs = rows[:, 1]
    if int(offs.min()) < 0 or int(offs.max()) + 9 + _MSG_HDR.size > len(buf):
        return False
    hdr = byte_rows(buf, offs, 9 + 2 + 4 + 8)
    if not (hdr[:, 0] == Opcode.MESSAGE).all():
        return False
    ch = np.ascontiguousarray(hdr[:, 9:11]).view('<u2').reshape(-1)
    log = np.ascontiguousarray(hdr[:, 15:23]).view('<u8').reshape(-1).astype(np.int64)
    return bool((ch == cids).all() and (log == rows[:, 0]).all())


def _scan_chunk(data: bytes, path: Path, chunk: ChunkRef,
                ) -> tuple[dict[int, I64Array], list[Schema], list[Channel]]:
    """Walk the records of a decompressed chunk: messages per channel, schemas, channels."""
    rows: dict[int, list[tuple[int, int]]] = {}
    defs: list[Any] = []
    pos, end = 0, len(data)
    try:
        while pos < end:
            op, body, pos_next = _frame(data, pos, end)
            if op == Opcode.MESSAGE:
                if pos_next - body < _MSG_HDR.size:
                    raise _CorruptError
                cid, _seq, log_time, _pub = _MSG_HDR.unpack_from(data, body)
                rows.setdefault(cid, []).append((log_time, pos))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                defs.append(_parse(data, op, body, pos_next))
            pos = pos_next
    except _CorruptError:
        msg = f'{path}: records inside the chunk at offset {chunk.offset} are corrupt'
        raise BagReadError(msg) from None
    index = {cid: np.array(r, dtype=np.int64).reshape(-1, 2) for cid, r in rows.items()}
    return (index, [d for d in defs if isinstance(d, Schema)],
            [d for d in defs if isinstance(d, Channel)])


def _chunk_ref(pos: int, body: int, rec: Chunk) -> ChunkRef:
    data_offset = body + 8 + 8 + 8 + 4 + 4 + len(rec.compression.encode()) + 8
    return ChunkRef(offset=pos, start_ns=rec.message_start_time,
                    end_ns=rec.message_end_time, compression=rec.compression,
                    data_offset=data_offset, compressed_size=len(rec.data),
                    uncompressed_size=rec.uncompressed_size)


def _build_index(path: Path, mm: Any, size: int) -> McapIndex:
    if size < len(MAGIC) or mm[:8] != MAGIC:
        head = bytes(mm[:8])
        kind = ''
        if head.startswith(b'SQLite f'):
            kind = ' (it is an SQLite database: a rosbag2 sqlite3 bag, not supported)'
        elif head.startswith(b'#ROSBAG'):
            kind = ' (it is a ROS 1 bag)'
        msg = f'{path}: not an MCAP file (no MCAP magic at the start){kind}'
        raise BagReadError(msg)
    try:
        op, body, data_start = _frame(mm, 8, size)
        if op != Opcode.HEADER:
            msg = f'{path}: MCAP file does not start with a Header record'
            raise BagReadError(msg)
        header: Header = _parse(mm, op, body, data_start)
    except _CorruptError:
        msg = f'{path}: truncated inside the MCAP header ({size} bytes)'
        raise BagReadError(msg) from None
    idx = McapIndex(path=path, size=size, profile=header.profile, library=header.library)
    problem = _read_summary(idx, mm, size)
    if problem is not None:
        idx = McapIndex(path=path, size=size, profile=header.profile, library=header.library)
        _linear_scan(idx, mm, data_start, summary_problem=problem)
    return idx


def _read_summary(idx: McapIndex, mm: Any, size: int) -> str | None:
    """Fill ``idx`` from the summary section.

    :return: ``None`` on success; ``''`` if the file is valid but must be scanned (no summary,
        unchunked messages); otherwise why the summary cannot be used.
    """
    if size < 8 + _FOOTER_LEN + 8 or mm[size - 8:size] != MAGIC:
        return 'no footer: the file was not closed (killed run or truncated copy)'
    foot = size - 8 - _FOOTER_LEN
    try:
        footer: Footer = _record_at(mm, foot, size - 8, Opcode.FOOTER)
    except _CorruptError:
        return 'footer record is corrupt'
    if footer.summary_start == 0:
        return ''  # a valid file that simply has no summary: scan it, but it is complete
    if not 8 < footer.summary_start <= foot:
        return f'footer points to a summary at offset {footer.summary_start} outside the file'
    # The CRC covers the summary and the footer up to its own crc field.
    if footer.summary_crc and zlib.crc32(mm[footer.summary_start:size - 8 - 4]) != (
            footer.summary_crc):
        return 'summary section fails its CRC check'
    pos, has_messages = footer.summary_start, False
    try:
        while pos < foot:
            op, body, end = _frame(mm, pos, foot)
            rec = _parse(mm, op, body, end)
            if isinstance(rec, Schema):
                idx.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                idx.channels[rec.id] = rec
            elif isinstance(rec, ChunkIndex):
                idx.chunks.append(ChunkRef(
                    offset=rec.chunk_start_offset, start_ns=rec.message_start_time,
                    end_ns=rec.message_end_time, compression=rec.compression,
                    data_offset=-1, compressed_size=rec.compressed_size,
                    uncompressed_size=rec.uncompressed_size,
                    index_offsets=dict(rec.message_index_offsets)))
            elif isinstance(rec, Statistics):
                has_messages = rec.message_count > 0
            elif isinstance(rec, MetadataIndex):
                idx.metadata_offsets.append(rec.offset)
            elif isinstance(rec, AttachmentIndex):
                idx.attachment_offsets.append(rec.offset)
            pos = end
    except _CorruptError:
        return 'summary section is corrupt'
    if (has_messages and not idx.chunks) or (idx.chunks and not idx.channels):
        return ''  # unchunked messages, or channels not repeated in the summary: scan
    for c in idx.chunks:  # where the chunk says its data is (a damaged header: see _decompress)
        c.data_offset = _data_offset(mm, c, size)
    idx.chunks.sort(key=lambda c: (c.start_ns, c.offset))
    idx.complete, idx.problem, idx.readable_end = True, None, size
    return None


def _data_offset(mm: Any, c: ChunkRef, size: int) -> int:
    """File offset of a chunk's compressed data, from its header's compression string."""
    pos = c.offset + 9 + 8 + 8 + 8 + 4
    if pos + 4 > size:
        return -1
    (n,) = struct.unpack_from('<I', mm, pos)
    return pos + 4 + n + 8


def _linear_scan(idx: McapIndex, mm: Any, pos: int, *, summary_problem: str) -> None:
    """Walk the data section; stop at the first truncated record or broken record frame.

    A chunk whose frame is intact but whose content is not (CRC, compression, inner records)
    is lost alone (:attr:`McapIndex.lost`) and the scan goes on after it.
    """
    path, size = idx.path, idx.size
    loose: dict[int, list[tuple[int, int]]] = {}  # channel -> (log_time, file offset)
    saw_data_end = after_lost = False
    lost_counts: dict[int, int] | None = None  # the Message Indexes of the last lost chunk
    while pos < size:
        try:
            op, body, end = _frame(mm, pos, size)
        except _CorruptError as exc:
            idx.problem = str(exc)
            break
        if after_lost and not Opcode.HEADER <= op <= Opcode.DATA_END:
            # A damaged chunk's length may be wrong too: what follows it is not a record.
            idx.problem = (f'no MCAP record after the lost chunk at offset {idx.lost[-1].offset}'
                           f' (opcode 0x{op:02x} at offset {pos}): the rest of the file is '
                           'unreadable')
            break
        after_lost = False
        if op == Opcode.MESSAGE_INDEX and lost_counts is not None and end - body >= 6:
            cid, n = struct.unpack_from('<HI', mm, body)
            lost_counts[cid] = n // 16
        elif op != Opcode.MESSAGE_INDEX:
            lost_counts = None
        if op == Opcode.CHUNK:
            try:
                rec = _parse(mm, op, body, end)
                ref = _chunk_ref(pos, body, rec)
                data = _decompress(path, mm, size, ref)
                ref.index, schemas, channels = _scan_chunk(data, path, ref)
            except (_CorruptError, BagReadError) as exc:
                # The record's frame fits the file: lose this chunk, read on after it.
                lost_counts = {}
                start = end_t = 0
                if end - body >= 16:
                    start, end_t = struct.unpack_from('<QQ', mm, body)
                reason = (str(exc).removeprefix(f'{path}: ') if isinstance(exc, BagReadError)
                          else f'chunk at offset {pos}: its header is corrupt')
                idx.lost.append(LostChunk(pos, start, end_t, reason, lost_counts))
                pos, after_lost = end, True
                continue
            for s in schemas:
                idx.schemas.setdefault(s.id, s)
            for c in channels:
                idx.channels.setdefault(c.id, c)
            idx.chunks.append(ref)
        elif op == Opcode.DATA_END:
            saw_data_end, pos = True, end
            break
        elif op == Opcode.FOOTER:
            break
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            try:
                rec = _parse(mm, op, body, end)
            except _CorruptError:
                idx.problem = f'record (opcode 0x{op:02x}) at offset {pos} is corrupt'
                break
            if isinstance(rec, Schema):
                idx.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                idx.channels[rec.id] = rec
            else:
                loose.setdefault(rec.channel_id, []).append((rec.log_time, pos))
        elif op == Opcode.METADATA:
            idx.metadata_offsets.append(pos)
        elif op == Opcode.ATTACHMENT:
            idx.attachment_offsets.append(pos)
        pos = end
    idx.readable_end = pos
    if saw_data_end and idx.problem is None and summary_problem:
        idx.problem = f'data section complete, but {summary_problem}'
    if idx.problem is None and not saw_data_end:
        idx.problem = summary_problem or 'file ends without a Data End record'
    if loose:
        times = [t for rows in loose.values() for t, _o in rows]
        idx.chunks.append(ChunkRef(
            offset=min(o for rows in loose.values() for _t, o in rows), start_ns=min(times),
            end_ns=max(times), compression='', data_offset=0, compressed_size=0,
            uncompressed_size=0, loose=True,
            index={c: np.array(r, dtype=np.int64).reshape(-1, 2) for c, r in loose.items()}))
    idx.chunks.sort(key=lambda c: (c.start_ns, c.offset))
    # A file with a valid footer but no summary (summary_start == 0) is complete as written.
    idx.complete = idx.problem is None
