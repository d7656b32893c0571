"""A small, strict MCAP indexer for the reader (MCAP spec v0 records, little endian).

It exists instead of ``mcap.reader`` for two reasons: speed (chunks are decompressed once
and messages located through the per-channel Message Index records, as numpy arrays, so a
500k-message bag is indexed in milliseconds) and recovery (a file without summary, cut by
a killed recorder or a full disk, is scanned record by record and is readable up to its last
complete chunk, with the reason it stopped kept in :attr:`McapIndex.problem`).
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..userfiles import open_regular
from .errors import BagReadError

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_REC = struct.Struct('<BQ')
_MSG_HDR = struct.Struct('<HIQQ')
_FOOTER_LEN = 1 + 8 + 20
#: Decompressed chunks a reader keeps, bytes.
CHUNK_CACHE_BYTES = 256 * 2**20

I64Array = npt.NDArray[np.int64]


class _TruncatedError(Exception):
    """A record runs past the end of its buffer."""


class _Cursor:
    __slots__ = ('buf', 'end', 'pos')

    def __init__(self, buf: Any, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def _take(self, n: int) -> int:
        p = self.pos
        if p + n > self.end:
            raise _TruncatedError
        self.pos = p + n
        return p

    def u8(self) -> int:
        return int(self.buf[self._take(1)])

    def u16(self) -> int:
        return int(_U16.unpack_from(self.buf, self._take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack_from(self.buf, self._take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack_from(self.buf, self._take(8))[0])

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.buf[p:p + n])

    def string(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode('utf-8')
        except UnicodeDecodeError:
            raise _TruncatedError from None

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        end = self._take(n) + n
        sub = _Cursor(self.buf, end - n, end)
        out: dict[str, str] = {}
        while sub.pos < end:
            key = sub.string()
            out[key] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        n = self.u32()
        start = self._take(n)
        if n % 10:
            raise _TruncatedError
        return {int(_U16.unpack_from(self.buf, start + i)[0]):
                int(_U64.unpack_from(self.buf, start + i + 2)[0]) for i in range(0, n, 10)}


@dataclass(frozen=True)
class SchemaRecord:
    """An MCAP Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    """An MCAP Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class MetadataRecord:
    """An MCAP Metadata record."""

    name: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class AttachmentRecord:
    """An MCAP Attachment record.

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
    uncompressed_crc: int
    index_offsets: dict[int, int] = field(default_factory=dict)
    index: dict[int, I64Array] | None = None
    loose: bool = False
    checked: bool = False


@dataclass(frozen=True)
class LostChunk:
    """A chunk whose messages cannot be read (it fails its CRC, does not decompress, or its
    records are corrupt); the chunks around it are read as usual.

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
    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    metadata_offsets: list[tuple[str, int]] = field(default_factory=list)
    attachment_offsets: list[int] = field(default_factory=list)
    channel_counts: dict[int, int] | None = None
    complete: bool = False
    problem: str | None = None
    readable_end: int = 0
    lost: list[LostChunk] = field(default_factory=list)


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

    # --- chunk access ---

    def chunk_bytes(self, chunk: ChunkRef) -> bytes:
        """Decompressed records of a chunk (the file itself for a loose pseudo-chunk).

        Recently used chunks are kept (up to :data:`CHUNK_CACHE_BYTES`) so that reading
        several topics one after the other decompresses each chunk once.
        """
        if chunk.loose:
            return self._mm  # type: ignore[no-any-return]
        data = self._cache.pop(chunk.offset, None)
        if data is None:
            data = _decompress(self.path, self._mm, chunk)
            self._cache_bytes += len(data)
            while self._cache and self._cache_bytes > CHUNK_CACHE_BYTES:
                _k, old = self._cache.popitem(last=False)
                self._cache_bytes -= len(old)
        self._cache[chunk.offset] = data
        return data

    def chunk_index(self, chunk: ChunkRef) -> dict[int, I64Array]:
        """channel -> (log_time, offset) rows of a chunk, from its Message Index records."""
        if chunk.index is None:
            chunk.index = self._read_message_indexes(chunk)
        return chunk.index

    def checked_chunk(self, chunk: ChunkRef) -> tuple[Any, dict[int, I64Array]]:
        """Chunk bytes and an index verified against them.

        Message Index records sit outside the CRC-checked chunk; if one points anywhere but
        at a Message record of its channel, the chunk itself is scanned instead.
        """
        buf = self.chunk_bytes(chunk)
        index = self.chunk_index(chunk)
        if not chunk.loose and not chunk.checked and not _index_matches(buf, index):
            chunk.index = _scan_chunk_messages(buf, self.path, chunk)[0]
            index = chunk.index
        chunk.checked = True  # the bytes are CRC-checked on every decompression
        return buf, index

    def verify_chunks(self) -> list[LostChunk]:
        """Decompress and check every chunk once; move each one that fails to
        :attr:`McapIndex.lost` (with the reason and, from its Message Index records, the
        messages lost per channel), so that readers see only intact chunks.

        A summary can be valid while a chunk it indexes is corrupt: without this, the bag
        looks healthy until a reader reaches that chunk, and then the whole read fails.
        """
        kept: list[ChunkRef] = []
        for chunk in self.index.chunks:
            if chunk.loose:
                kept.append(chunk)
                continue
            try:
                self.checked_chunk(chunk)
            except BagReadError as exc:
                counts = None
                if chunk.index_offsets:
                    try:
                        counts = {cid: len(rows) for cid, rows in
                                  self._index_records(chunk).items()}
                    except (_TruncatedError, ValueError):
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
        out: dict[int, I64Array] = {}
        for cid, off in chunk.index_offsets.items():
            cur = _Cursor(self._mm, off, self.index.size)
            op = cur.u8()
            cur.u64()
            if op != OP_MESSAGE_INDEX or cur.u16() != cid:
                raise _TruncatedError
            n = cur.u32()
            start = cur._take(n)
            rows = np.frombuffer(self._mm, dtype='<u8', count=n // 8, offset=start)
            out[cid] = rows.astype(np.int64).reshape(-1, 2)
        return out

    def _read_message_indexes(self, chunk: ChunkRef) -> dict[int, I64Array]:
        if chunk.index_offsets:
            try:
                return self._index_records(chunk)
            except (_TruncatedError, ValueError):
                pass  # fall back to scanning the chunk itself
        return _scan_chunk_messages(self.chunk_bytes(chunk), self.path, chunk)[0]

    def read_metadata(self) -> list[MetadataRecord]:
        """All Metadata records, in file order."""
        out: list[MetadataRecord] = []
        for _name, off in self.index.metadata_offsets:
            try:
                cur = _Cursor(self._mm, off, self.index.size)
                if cur.u8() != OP_METADATA:
                    raise _TruncatedError
                length = cur.u64()
                cur.end = min(cur.end, cur.pos + length)
                out.append(MetadataRecord(name=cur.string(), metadata=cur.str_map()))
            except _TruncatedError:
                msg = f'{self.path}: Metadata record at offset {off} is corrupt'
                raise BagReadError(msg) from None
        return out

    def read_attachments(self) -> list[AttachmentRecord]:
        """All Attachment records, in file order."""
        out: list[AttachmentRecord] = []
        for off in self.index.attachment_offsets:
            try:
                cur = _Cursor(self._mm, off, self.index.size)
                if cur.u8() != OP_ATTACHMENT:
                    raise _TruncatedError
                length = cur.u64()
                cur.end = min(cur.end, cur.pos + length)
                log_time, create_time = cur.u64(), cur.u64()
                name, media_type = cur.string(), cur.string()
                data = cur.raw(cur.u64())
                out.append(AttachmentRecord(name, media_type, log_time, create_time, data))
            except _TruncatedError:
                msg = f'{self.path}: Attachment record at offset {off} is corrupt'
                raise BagReadError(msg) from None
        return out


def _index_matches(buf: Any, index: dict[int, I64Array]) -> bool:
    """Every row points at a whole Message record of its channel inside ``buf``."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    n = len(arr)
    for cid, rows in index.items():
        if len(rows) == 0:
            continue
        offs = rows[:, 1]
        if offs.min() < 0 or offs.max() > n - 31:
            return False
        hdr = arr[offs[:, None] + np.arange(11, dtype=np.int64)]
        if (hdr[:, 0] != OP_MESSAGE).any():
            return False
        length = np.ascontiguousarray(hdr[:, 1:9]).view('<u8').reshape(-1)
        channel = np.ascontiguousarray(hdr[:, 9:11]).view('<u2').reshape(-1)
        if (channel != cid).any() or (length < 22).any() or (
                offs.astype(np.uint64) + 9 + length > n).any():
            return False
    return True


def _decompress(path: Path, mm: Any, chunk: ChunkRef) -> bytes:
    raw = mm[chunk.data_offset:chunk.data_offset + chunk.compressed_size]
    try:
        if chunk.compression == '':
            data = bytes(raw)
        elif chunk.compression == 'zstd':
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(
                raw, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == 'lz4':
            try:
                import lz4.frame  # type: ignore[import-untyped]
            except ImportError:
                msg = f'{path}: chunk at offset {chunk.offset} is lz4; install the lz4 package'
                raise BagReadError(msg) from None
            data = lz4.frame.decompress(raw)
        else:
            msg = (f'{path}: chunk at offset {chunk.offset} uses unknown compression '
                   f'{chunk.compression!r}')
            raise BagReadError(msg)
    except BagReadError:
        raise
    except Exception as exc:  # zstd/lz4 raise their own error types on corrupt input
        msg = f'{path}: chunk at offset {chunk.offset} does not decompress ({exc})'
        raise BagReadError(msg) from None
    if len(data) != chunk.uncompressed_size:
        msg = (f'{path}: chunk at offset {chunk.offset} decompresses to {len(data)} bytes, '
               f'expected {chunk.uncompressed_size}')
        raise BagReadError(msg)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        msg = f'{path}: chunk at offset {chunk.offset} fails its CRC check (corrupt data)'
        raise BagReadError(msg)
    return data


def _scan_chunk_messages(
    data: bytes, path: Path, chunk: ChunkRef,
) -> tuple[dict[int, I64Array], list[SchemaRecord], list[ChannelRecord]]:
    """Walk the records of a decompressed chunk: messages per channel, schemas, channels."""
    rows: dict[int, list[tuple[int, int]]] = {}
    schemas: list[SchemaRecord] = []
    channels: list[ChannelRecord] = []
    pos, end = 0, len(data)
    try:
        while pos < end:
            if pos + 9 > end:
                raise _TruncatedError
            op, length = _REC.unpack_from(data, pos)
            body = pos + 9
            if body + length > end:
                raise _TruncatedError
            if op == OP_MESSAGE:
                cid, _seq, log_time, _pub = _MSG_HDR.unpack_from(data, body)
                rows.setdefault(cid, []).append((log_time, pos))
            elif op == OP_SCHEMA:
                schemas.append(_parse_schema(_Cursor(data, body, body + length)))
            elif op == OP_CHANNEL:
                channels.append(_parse_channel(_Cursor(data, body, body + length)))
            pos = body + length
    except (_TruncatedError, struct.error):
        msg = f'{path}: records inside the chunk at offset {chunk.offset} are corrupt'
        raise BagReadError(msg) from None
    index = {cid: np.array(r, dtype=np.int64).reshape(-1, 2) for cid, r in rows.items()}
    return index, schemas, channels


def _parse_schema(cur: _Cursor) -> SchemaRecord:
    sid = cur.u16()
    name = cur.string()
    encoding = cur.string()
    data = cur.raw(cur.u32())
    return SchemaRecord(sid, name, encoding, data)


def _parse_channel(cur: _Cursor) -> ChannelRecord:
    cid = cur.u16()
    sid = cur.u16()
    topic = cur.string()
    encoding = cur.string()
    return ChannelRecord(cid, sid, topic, encoding, cur.str_map())


def _parse_chunk_header(cur: _Cursor, offset: int) -> ChunkRef:
    start, end_t, usize, crc = cur.u64(), cur.u64(), cur.u64(), cur.u32()
    compression = cur.string()
    csize = cur.u64()
    data_offset = cur._take(csize)
    return ChunkRef(offset=offset, start_ns=start, end_ns=end_t, compression=compression,
                    data_offset=data_offset, compressed_size=csize, uncompressed_size=usize,
                    uncompressed_crc=crc)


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
    cur = _Cursor(mm, 8, size)
    try:
        if cur.u8() != OP_HEADER:
            msg = f'{path}: MCAP file does not start with a Header record'
            raise BagReadError(msg)
        length = cur.u64()
        cur.end = min(size, cur.pos + length)
        if cur.pos + length > size:
            raise _TruncatedError
        profile = cur.string()
        library = cur.string()
    except _TruncatedError:
        msg = f'{path}: truncated inside the MCAP header ({size} bytes)'
        raise BagReadError(msg) from None
    idx = McapIndex(path=path, size=size, profile=profile, library=library)
    data_start = 8 + 9 + length
    summary_problem = _read_summary(idx, mm, size)
    if summary_problem is not None:
        idx.schemas.clear()
        idx.channels.clear()
        idx.chunks.clear()
        idx.lost.clear()
        idx.metadata_offsets.clear()
        idx.attachment_offsets.clear()
        idx.channel_counts = None
        _linear_scan(idx, mm, data_start, size, summary_problem=summary_problem)
    return idx


def _add_definition(op: int, rec: _Cursor, idx: McapIndex) -> bool:
    """Index a Schema or Channel record; False for any other record."""
    if op == OP_SCHEMA:
        s = _parse_schema(rec)
        idx.schemas[s.id] = s
        return True
    if op == OP_CHANNEL:
        c = _parse_channel(rec)
        idx.channels[c.id] = c
        return True
    return False


def _read_summary(idx: McapIndex, mm: Any, size: int) -> str | None:
    """Fill ``idx`` from the summary section.

    :return: ``None`` on success; ``''`` if the file is valid but must be scanned (no summary,
        unchunked messages); otherwise why the summary cannot be used.
    """
    if size < 8 + _FOOTER_LEN + 8 or mm[size - 8:size] != MAGIC:
        return 'no footer: the file was not closed (killed run or truncated copy)'
    foot = size - 8 - _FOOTER_LEN
    cur = _Cursor(mm, foot, size - 8)
    try:
        if cur.u8() != OP_FOOTER or cur.u64() != 20:
            return 'footer record is corrupt'
        summary_start, _offsets_start, summary_crc = cur.u64(), cur.u64(), cur.u32()
    except _TruncatedError:
        return 'footer record is corrupt'
    if summary_start == 0:
        # A valid file that simply has no summary: scan it, but it is complete.
        return ''
    if not 8 < summary_start <= foot:
        return f'footer points to a summary at offset {summary_start} outside the file'
    if summary_crc:
        crc = zlib.crc32(mm[summary_start:foot + 1 + 8 + 8 + 8])
        if crc != summary_crc:
            return 'summary section fails its CRC check'
    pos = summary_start
    has_messages = False
    try:
        while pos < foot:
            op, length = _REC.unpack_from(mm, pos)
            body = pos + 9
            if body + length > foot:
                raise _TruncatedError
            rec = _Cursor(mm, body, body + length)
            if _add_definition(op, rec, idx):
                pass
            elif op == OP_CHUNK_INDEX:
                start, end_t = rec.u64(), rec.u64()
                chunk_off, _chunk_len = rec.u64(), rec.u64()
                index_offsets = rec.u16_u64_map()
                _index_len = rec.u64()
                compression = rec.string()
                csize, usize = rec.u64(), rec.u64()
                try:
                    idx.chunks.append(_chunk_from_index(
                        mm, size, chunk_off, start, end_t, compression, csize, usize,
                        index_offsets))
                except (_TruncatedError, struct.error):
                    # The summary is CRC-checked; the chunk's own header is damaged.
                    idx.lost.append(LostChunk(
                        offset=chunk_off, start_ns=start, end_ns=end_t,
                        reason=f'chunk at offset {chunk_off}: its header is corrupt (it does '
                        'not match its Chunk Index)', channel_counts=_index_counts(
                            mm, size, index_offsets)))
            elif op == OP_STATISTICS:
                message_count = rec.u64()
                rec.u16()
                rec.u32()
                rec.u32()
                rec.u32()
                rec.u32()
                rec.u64()
                rec.u64()
                idx.channel_counts = rec.u16_u64_map()
                has_messages = message_count > 0
            elif op == OP_METADATA_INDEX:
                off, _len = rec.u64(), rec.u64()
                idx.metadata_offsets.append((rec.string(), off))
            elif op == OP_ATTACHMENT_INDEX:
                idx.attachment_offsets.append(rec.u64())
            pos = body + length
    except (_TruncatedError, struct.error, BagReadError):
        return 'summary section is corrupt'
    if (has_messages and not idx.chunks and not idx.lost) or (idx.chunks and not idx.channels):
        # Unchunked messages, or channels not repeated in the summary: scan for them.
        return ''
    idx.chunks.sort(key=lambda c: (c.start_ns, c.offset))
    idx.complete = True
    idx.problem = None
    idx.readable_end = size
    return None


def _index_counts(mm: Any, size: int, index_offsets: dict[int, int]) -> dict[int, int] | None:
    """Messages per channel from a chunk's Message Index records; ``None`` if unreadable."""
    out: dict[int, int] = {}
    try:
        for cid, off in index_offsets.items():
            cur = _Cursor(mm, off, size)
            if cur.u8() != OP_MESSAGE_INDEX:
                return None
            cur.u64()
            if cur.u16() != cid:
                return None
            out[cid] = cur.u32() // 16
    except _TruncatedError:
        return None
    return out


def _chunk_from_index(mm: Any, size: int, chunk_off: int, start: int, end_t: int,
                      compression: str, csize: int, usize: int,
                      index_offsets: dict[int, int]) -> ChunkRef:
    cur = _Cursor(mm, chunk_off, size)
    if cur.u8() != OP_CHUNK:
        raise _TruncatedError
    cur.u64()
    ref = _parse_chunk_header(cur, chunk_off)
    if ref.compression != compression or ref.compressed_size != csize or \
            ref.uncompressed_size != usize or (ref.start_ns, ref.end_ns) != (start, end_t):
        raise _TruncatedError
    ref.index_offsets = index_offsets
    return ref


def _lost_in_scan(path: Path, mm: Any, pos: int, body: int, length: int, exc: Exception,
                  counts: dict[int, int]) -> LostChunk:
    start = end = 0
    if length >= 16:
        start, end = _U64.unpack_from(mm, body)[0], _U64.unpack_from(mm, body + 8)[0]
    if isinstance(exc, BagReadError):
        reason = str(exc).removeprefix(f'{path}: ')
    else:
        reason = f'chunk at offset {pos}: its header is corrupt'
    return LostChunk(offset=pos, start_ns=start, end_ns=end, reason=reason,
                     channel_counts=counts)


def _linear_scan(idx: McapIndex, mm: Any, pos: int, size: int, *, summary_problem: str) -> None:
    """Walk the data section; stop at the first truncated record or broken record frame.

    A chunk whose frame is intact but whose content is not (CRC, compression, inner records)
    is lost alone (:attr:`McapIndex.lost`) and the scan goes on after it.
    """
    path = idx.path
    loose: list[tuple[int, int, int]] = []  # (channel, log_time, file offset)
    counts: dict[int, int] = {}
    saw_data_end = False
    after_lost = False
    lost_counts: dict[int, int] | None = None  # the Message Indexes of the last lost chunk
    while pos < size:
        if pos + 9 > size:
            idx.problem = f'file ends inside a record header at offset {pos} ({size} bytes)'
            break
        op, length = _REC.unpack_from(mm, pos)
        body = pos + 9
        if body + length > size:
            idx.problem = (f'record (opcode 0x{op:02x}) at offset {pos} is cut off: '
                           f'{body + length - size} of its {length} bytes are missing')
            break
        if after_lost and not OP_HEADER <= op <= OP_DATA_END:
            # A damaged chunk's length may be wrong too: what follows it is not a record.
            idx.problem = (f'no MCAP record after the lost chunk at offset {idx.lost[-1].offset}'
                           f' (opcode 0x{op:02x} at offset {pos}): the rest of the file is '
                           'unreadable')
            break
        after_lost = False
        rec = _Cursor(mm, body, body + length)
        try:
            if op == OP_MESSAGE_INDEX:
                if lost_counts is not None and length >= 6:
                    cid, n = _U16.unpack_from(mm, body)[0], _U32.unpack_from(mm, body + 2)[0]
                    lost_counts[cid] = n // 16
            else:
                lost_counts = None
            if _add_definition(op, rec, idx):
                pass
            elif op == OP_MESSAGE:
                cid, _seq, log_time, _pub = _MSG_HDR.unpack_from(mm, body)
                loose.append((cid, log_time, pos))
                counts[cid] = counts.get(cid, 0) + 1
            elif op == OP_CHUNK:
                try:
                    ref = _parse_chunk_header(rec, pos)
                    data = _decompress(path, mm, ref)
                    ref.index, schemas, channels = _scan_chunk_messages(data, path, ref)
                except (_TruncatedError, struct.error, BagReadError) as exc:
                    # The record's frame fits the file: lose this chunk, read on after it.
                    lost_counts = {}
                    idx.lost.append(_lost_in_scan(path, mm, pos, body, length, exc,
                                                  lost_counts))
                    pos = body + length
                    after_lost = True
                    continue
                for s in schemas:
                    idx.schemas.setdefault(s.id, s)
                for c in channels:
                    idx.channels.setdefault(c.id, c)
                for cid, rows in ref.index.items():
                    counts[cid] = counts.get(cid, 0) + len(rows)
                idx.chunks.append(ref)
            elif op == OP_METADATA:
                idx.metadata_offsets.append((rec.string(), pos))
            elif op == OP_ATTACHMENT:
                idx.attachment_offsets.append(pos)
            elif op == OP_DATA_END:
                saw_data_end = True
                pos = body + length
                break
            elif op == OP_FOOTER:
                break
        except (_TruncatedError, struct.error):
            idx.problem = f'record (opcode 0x{op:02x}) at offset {pos} is corrupt'
            break
        except BagReadError as exc:
            idx.problem = str(exc).removeprefix(f'{path}: ')
            break
        pos = body + length
    idx.readable_end = pos
    if saw_data_end and idx.problem is None and summary_problem:
        idx.problem = f'data section complete, but {summary_problem}'
    if idx.problem is None and not saw_data_end:
        idx.problem = summary_problem or 'file ends without a Data End record'
    if loose:
        rows_by_ch: dict[int, list[tuple[int, int]]] = {}
        for cid, t, off in loose:
            rows_by_ch.setdefault(cid, []).append((t, off))
        times = [t for _c, t, _o in loose]
        idx.chunks.append(ChunkRef(
            offset=loose[0][2], start_ns=min(times), end_ns=max(times), compression='',
            data_offset=0, compressed_size=0, uncompressed_size=0, uncompressed_crc=0,
            index={c: np.array(r, dtype=np.int64).reshape(-1, 2)
                   for c, r in rows_by_ch.items()},
            loose=True))
    idx.chunks.sort(key=lambda c: (c.start_ns, c.offset))
    idx.channel_counts = counts
    # A file with a valid footer but no summary (summary_start == 0) is complete as written.
    idx.complete = idx.problem is None
