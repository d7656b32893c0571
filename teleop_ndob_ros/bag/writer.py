"""Write rosbag2 (Jazzy, metadata v9, MCAP storage) bags from raw CDR bytes.

A bag is a directory ``DIR`` holding ``DIR/<basename>_0.mcap`` and ``DIR/metadata.yaml``,
laid out as ``rosbag2_storage_mcap`` does it:

* header profile ``ros2``; one Schema per type (encoding ``ros2msg``, data = the installed
  definitions concatenated, see :mod:`.msgdefs`); one Channel per topic with message
  encoding ``cdr`` and metadata ``offered_qos_profiles`` (a YAML string) and
  ``topic_type_hash``;
* chunked, zstd-compressed, with message indexes and a full summary;
* on close a Metadata record named ``rosbag2`` whose ``serialized_metadata`` is the
  metadata.yaml map, then metadata.yaml itself (version 9, ``ros_distro: jazzy``).

Messages are written as they come (nothing is deserialized). The open chunk's messages are
held until it closes and then handed to mcap's Writer sorted by log time (ties in arrival
order), so every chunk is in log-time order (``mcap doctor --strict-message-order``) even when
a recorder receives them out of order. Chunks are closed when they
reach ``chunk_size`` bytes or ``chunk_interval_s`` of wall time, whichever is first, and
written straight to the file descriptor (no user-space buffer), so a killed run loses at
most the chunk in progress and stays readable (:func:`teleop_ndob_ros.bag.info.reindex`
rebuilds the summary and metadata.yaml).

A closed chunk's messages are packed into Message records at once
(:func:`.bulk.pending_block`) and handed to mcap's chunk builder where its ``add_message``
would take them one by one: the same bytes, under half the CPU per message
(docs/bags.md, "Live chunks").

:meth:`BagWriter.write_records` takes many messages at once (a :class:`.bulk.RecordBlock`
of Message records built with numpy, as ``record_result`` builds an offline run) and writes
them as whole chunks: the same file as :meth:`~BagWriter.write` of each, cut into the same
chunks, without the per-message Python of mcap's ``add_message`` (:mod:`.bulk`).

Timestamps are the caller's: ``log_time`` is the receive time and ``publish_time`` the send
time, int ns (see docs/bags.md, "The clock of the timeline", for which clock the rig uses).

Longer than 400 lines because :class:`BagWriter` is one locked state machine (open chunk, counts,
failure, close) over mcap's Writer; its parts cannot fail or close separately.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap import __version__ as _mcap_version
from mcap.writer import CompressionType, IndexType, Writer

from .. import __version__ as _package_version
from .bulk import RecordBlock, add_chunk, chunk_internals, chunk_spans, pending_block
from .errors import BagExistsError, BagWriteError
from .metadata import BagMetadata, TopicMetadata
from .msgdefs import MessageDefinition, get_message_definition, normalize_type_name
from .qos import QosProfileSpec, qos_profiles_yaml

#: The MCAP Header ``library`` field. rosbag2 leaves libmcap's default ("libmcap <version>",
#: the writing library and its version); we name ours the same way.
LIBRARY = f'teleop_ndob_ros {_package_version}; mcap-python {_mcap_version}'
PROFILE = 'ros2'
SERIALIZATION_FORMAT = 'cdr'
#: Name of the MCAP Metadata record holding the run record (parameters, command line, ...).
RUN_RECORD_NAME = 'teleop_ndob_ros.run'
#: Name of rosbag2's own Metadata record.
ROSBAG2_RECORD_NAME = 'rosbag2'
#: Name of the Metadata record the recorder writes at start (clock, topics), so that even a
#: killed run says what its timeline is.
RECORDER_RECORD_NAME = 'teleop_ndob_ros.recorder'
#: metadata.yaml ``custom_data`` key: ``sim`` (lockstep, /clock) or ``ros`` (ROS wall clock).
CLOCK_KEY = 'teleop_ndob_ros.clock'

# 256 KiB: ~0.25 s of the 1 kHz graph (8 topics, ~130 B per message record); the wall-clock
# interval bounds the loss for slower streams.
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_CHUNK_INTERVAL_S = 1.0

# Indirection so tests can make the disk "fill up" at a chosen byte.
_os_write = os.write


class _DirectFile:
    """Unbuffered file for the mcap Writer: every write goes to the fd at once.

    mcap's Writer hands a whole record (or whole chunk plus its indexes) to ``write``, so
    what reaches the fd is always a prefix of complete records plus at most one partial one.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data: Any) -> int:
        view = memoryview(data).cast('B')
        total = len(view)
        while view:
            n = _os_write(self._fd, view)
            if n <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self._pos += n
            view = view[n:]
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        return None

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


def _looks_like_bag(path: Path) -> bool:
    return all(
        p.name == 'metadata.yaml' or '.mcap' in p.name or p.name.endswith('.yaml.tmp')
        for p in path.iterdir()
    )


class BagWriter:
    """Writes one rosbag2 bag directory.

    :param path: the bag directory to create.
    :param overwrite: replace an existing bag directory (only one that holds nothing but
        metadata.yaml and .mcap files).
    :param chunk_size: close a chunk once it holds this many bytes.
    :param chunk_interval_s: close a chunk once it has been open this long (wall time), s.
    :param compression: ``zstd`` or ``none``.
    :param custom_data: ``custom_data`` strings of metadata.yaml.
    :raises BagExistsError: if ``path`` exists and ``overwrite`` is false.
    :raises BagWriteError: if the directory or file cannot be created (before any write).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S,
        compression: str = 'zstd',
        custom_data: Mapping[str, str] | None = None,
        _file_name: str | None = None,
    ) -> None:
        self.path = Path(path).absolute()
        if chunk_size <= 0:
            msg = f'chunk_size must be > 0 bytes, got {chunk_size}'
            raise BagWriteError(msg)
        if not chunk_interval_s > 0:
            msg = f'chunk_interval_s must be > 0 s, got {chunk_interval_s}'
            raise BagWriteError(msg)
        if compression not in ('zstd', 'none'):
            msg = f"compression must be 'zstd' or 'none', got {compression!r}"
            raise BagWriteError(msg)
        self._prepare_directory(overwrite=overwrite)
        # rosbag2 names the first (only) storage file <basename>_0.mcap; reindex keeps the
        # name a bag already has.
        self.mcap_path = self.path / (_file_name or f'{self.path.name}_0.mcap')
        try:
            self._file = _DirectFile(self.mcap_path)
        except OSError as exc:
            msg = f'cannot create {self.mcap_path}: {exc.strerror or exc}'
            raise BagWriteError(msg) from None
        self._writer = Writer(
            self._file,  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD if compression == 'zstd' else CompressionType.NONE,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
        )
        self._lock = threading.Lock()
        self._chunk_interval_s = chunk_interval_s
        self._custom_data = dict(custom_data or {})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[int, TopicMetadata] = {}
        self._counts: dict[int, int] = {}
        self._min_ns: int | None = None
        self._max_ns: int | None = None
        self._chunk_opened = time.monotonic()
        # The open chunk: (log, arrival, channel, data, publish, sequence), its bytes, and
        # whether it arrived in log-time order.
        self._pending: list[tuple[int, int, int, bytes, int, int]] = []
        self._pending_bytes = 0
        self._pending_sorted = True
        self._chunk_size = chunk_size
        self._failed: BagWriteError | None = None
        self._closed = False
        self._guard(lambda: self._writer.start(profile=PROFILE, library=LIBRARY), 'the header')

    def _prepare_directory(self, *, overwrite: bool) -> None:
        path = self.path
        if path.exists() or path.is_symlink():
            if not overwrite:
                msg = f'output {path} already exists (pass overwrite to replace it)'
                raise BagExistsError(msg)
            if not path.is_dir():
                msg = f'output {path} exists and is not a directory; not replacing it'
                raise BagWriteError(msg)
            if not _looks_like_bag(path):
                msg = (f'output {path} holds files other than metadata.yaml and .mcap; '
                       'refusing to delete it')
                raise BagWriteError(msg)
            try:
                shutil.rmtree(path)
            except OSError as exc:
                msg = f'cannot remove existing bag {path}: {exc.strerror or exc}'
                raise BagWriteError(msg) from None
        parent = path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f'cannot create the parent directory of bag {path}: {exc.strerror or exc}'
            raise BagWriteError(msg) from None
        if not parent.is_dir():
            msg = f'cannot create bag {path}: parent {parent} is not a directory'
            raise BagWriteError(msg)
        try:
            path.mkdir()
        except OSError as exc:
            msg = f'cannot create bag directory {path}: {exc.strerror or exc}'
            raise BagWriteError(msg) from None

    # --- plumbing ---

    def _check_open(self) -> None:
        if self._failed is not None:
            raise self._failed
        if self._closed:
            msg = f'bag {self.path} is closed'
            raise BagWriteError(msg)

    def _fail(self, exc: OSError, what: str) -> BagWriteError:
        """Remember a failed write as a BagWriteError that names the bag and the remedy."""
        reason = 'disk full (ENOSPC)' if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        msg = (f'bag {self.path}: writing {what} failed: {reason}. What was written is '
               f'readable up to its last complete chunk; run `teleop-ndob reindex '
               f'{self.path}` once the disk has room')
        self._failed = BagWriteError(msg)
        return self._failed

    def _guard(self, action: Any, what: str) -> Any:
        """Run a write action; turn OSError into BagWriteError and remember the failure."""
        self._check_open()
        try:
            return action()
        except OSError as exc:
            raise self._fail(exc, what) from None

    @property
    def failed(self) -> bool:
        """True once a write failed (the bag then takes no more data)."""
        return self._failed is not None

    # --- API ---

    def add_topic(
        self,
        name: str,
        type_name: str,
        *,
        qos: QosProfileSpec | Sequence[QosProfileSpec] | None = None,
        definition: MessageDefinition | None = None,
    ) -> int:
        """Register a topic; returns its channel id (pass it to :meth:`write` for speed).

        :param name: topic name as it is on the graph (absolute, e.g. ``/master/joint_states``).
        :param type_name: ``pkg/msg/Type``.
        :param qos: the publishers' offered QoS profile(s), stored like rosbag2 does.
        :param definition: schema to store; default: the installed one (:mod:`.msgdefs`).
        :raises BagWriteError: if the topic exists or the type is not installed.
        """
        full_type = normalize_type_name(type_name)
        if definition is None:
            definition = get_message_definition(full_type)
        profiles: tuple[QosProfileSpec, ...]
        if qos is None:
            profiles = ()
        elif isinstance(qos, QosProfileSpec):
            profiles = (qos,)
        else:
            profiles = tuple(qos)
        with self._lock:
            if name in self._channels:
                msg = f'bag {self.path}: topic {name!r} was already added'
                raise BagWriteError(msg)
            schema_id = self._schemas.get(full_type)
            if schema_id is None:
                schema_id = self._guard(lambda: self._writer.register_schema(
                    name=full_type, encoding=definition.encoding,
                    data=definition.text.encode('utf-8')), f'the schema of {full_type}')
                self._schemas[full_type] = schema_id
            metadata = {
                'offered_qos_profiles': qos_profiles_yaml(profiles),
                'topic_type_hash': definition.type_hash,
            }
            channel_id: int = self._guard(lambda: self._writer.register_channel(
                topic=name, message_encoding=SERIALIZATION_FORMAT, schema_id=schema_id,
                metadata=metadata), f'the channel of {name}')
            self._channels[name] = channel_id
            self._topics[channel_id] = TopicMetadata(
                name=name, type_name=full_type, message_count=0,
                serialization_format=SERIALIZATION_FORMAT, offered_qos_profiles=profiles,
                type_description_hash=definition.type_hash)
            self._counts[channel_id] = 0
            return channel_id

    def _add_raw_channel(self, *, topic: str, schema_name: str, schema_encoding: str,
                         schema_data: bytes, message_encoding: str,
                         metadata: Mapping[str, str], topic_meta: TopicMetadata) -> int:
        """Copy a channel verbatim from another file (used by reindex)."""
        with self._lock:
            key = f'{schema_name}\0{schema_encoding}\0{schema_data!r}'
            schema_id = self._schemas.get(key)
            if schema_id is None:
                schema_id = self._guard(lambda: self._writer.register_schema(
                    name=schema_name, encoding=schema_encoding, data=schema_data),
                    f'the schema of {schema_name}')
                self._schemas[key] = schema_id
            channel_id: int = self._guard(lambda: self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                metadata=dict(metadata)), f'the channel of {topic}')
            self._channels[topic] = channel_id
            self._topics[channel_id] = topic_meta
            self._counts[channel_id] = 0
            return channel_id

    def channel_id(self, name: str) -> int:
        """The channel id of an added topic."""
        try:
            return self._channels[name]
        except KeyError:
            msg = f'bag {self.path}: unknown topic {name!r}; add_topic() it first'
            raise BagWriteError(msg) from None

    def write(self, topic: str | int, data: bytes, log_time_ns: int, publish_time_ns: int,
              *, sequence: int = 0) -> None:
        """Write one serialized (CDR) message.

        :param topic: topic name or the channel id :meth:`add_topic` returned.
        :param data: the raw CDR bytes, encapsulation header included.
        :param log_time_ns: receive time, ns.
        :param publish_time_ns: send time, ns.
        :param sequence: publisher sequence number, if known.
        :raises BagWriteError: on an unknown topic or a failed write (e.g. disk full).
        """
        cid = topic if isinstance(topic, int) else self.channel_id(topic)
        self.write_many(((cid, data, log_time_ns, publish_time_ns, sequence),))

    def _bad_message(self, cid: int, log_time_ns: int, publish_time_ns: int) -> BagWriteError:
        if cid not in self._counts:
            return BagWriteError(f'bag {self.path}: unknown channel id {cid}')
        return BagWriteError(f'bag {self.path}: negative timestamp (log {log_time_ns} ns, '
                             f'publish {publish_time_ns} ns) on {self._topics[cid].name}')

    def write_many(self, items: Iterable[tuple[int, bytes, int, int, int]]) -> None:
        """Write serialized messages ``(channel id, CDR bytes, log ns, publish ns,
        sequence)``: the file holds what :meth:`write` of each in turn would give it (a
        chunk closes after the message that fills it), under one lock, and the wall-clock
        close of ``chunk_interval_s`` is checked once, after the last. The recorder's write
        thread writes each batch it takes this way; :meth:`write` is one message of it.

        :raises BagWriteError: on an unknown channel id or a negative timestamp (the
            messages before it are written), or a failed write (e.g. disk full).
        """
        with self._lock:
            self._check_open()
            counts = self._counts
            pending = self._pending
            size = self._chunk_size
            lo, hi = self._min_ns, self._max_ns
            try:
                for cid, data, log, pub, seq in items:
                    if cid not in counts or log < 0 or pub < 0:
                        raise self._bad_message(cid, log, pub)
                    if pending and log < pending[-1][0]:
                        self._pending_sorted = False
                    pending.append((log, len(pending), cid, data, pub, seq & 0xFFFFFFFF))
                    counts[cid] += 1
                    if lo is None or log < lo:
                        lo = log
                    if hi is None or log > hi:
                        hi = log
                    self._pending_bytes += len(data)
                    if self._pending_bytes >= size:
                        self._close_chunk()
                        pending = self._pending
            finally:
                self._min_ns, self._max_ns = lo, hi
            if time.monotonic() - self._chunk_opened >= self._chunk_interval_s:
                self._close_chunk()

    def write_records(self, block: RecordBlock) -> None:
        """Write many messages at once, as whole chunks (:mod:`.bulk`).

        The chunk in progress is closed first; then the file holds what :meth:`write` of
        each message in turn would give it, without the wall-clock closes of
        ``chunk_interval_s``. A block not in log-time order, or an mcap Writer whose chunk
        builder :func:`.bulk.chunk_internals` does not find, goes through :meth:`write`.

        :raises BagWriteError: on an unknown channel id, a negative timestamp or a failed
            write (e.g. disk full).
        """
        if not len(block):
            return
        ids, counts = np.unique(block.channel_id, return_counts=True)
        unknown = sorted(set(ids.tolist()) - set(self._counts))
        if unknown:
            msg = f'bag {self.path}: unknown channel id(s) {unknown}'
            raise BagWriteError(msg)
        if int(block.log_time.min()) < 0 or int(block.publish_time.min()) < 0:
            msg = f'bag {self.path}: negative timestamp in a block of {len(block)} messages'
            raise BagWriteError(msg)
        internals = chunk_internals(self._writer)
        if internals is None or bool(np.any(np.diff(block.log_time) < 0)):
            for i in range(len(block)):
                self.write(int(block.channel_id[i]), block.data(i), int(block.log_time[i]),
                           int(block.publish_time[i]), sequence=int(block.sequence[i]))
            return
        with self._lock:
            self._check_open()
            self._close_chunk()
            for cid, n in zip(ids.tolist(), counts.tolist()):
                self._counts[cid] += n
            lo, hi = int(block.log_time[0]), int(block.log_time[-1])
            self._min_ns = lo if self._min_ns is None else min(self._min_ns, lo)
            self._max_ns = hi if self._max_ns is None else max(self._max_ns, hi)
            for a, b in chunk_spans(block, self._chunk_size, open_bytes=internals[0].count):
                self._guard(lambda a=a, b=b: add_chunk(self._writer, internals, block, a, b),
                            'a chunk')
            self._chunk_opened = time.monotonic()

    def _close_chunk(self) -> None:
        """Hand the open chunk's messages to mcap in log-time order and write the chunk."""
        self._chunk_opened = time.monotonic()
        pending = self._pending
        if not self._pending_sorted:
            pending.sort(key=lambda m: (m[0], m[1]))
        self._pending, self._pending_bytes, self._pending_sorted = [], 0, True
        internals = chunk_internals(self._writer) if pending else None
        if internals is not None:  # the records at once (.bulk): the bytes add_message writes
            block = pending_block(pending)
            for a, b in chunk_spans(block, self._chunk_size, open_bytes=internals[0].count,
                                    one_open_chunk=True):
                self._guard(lambda a=a, b=b: add_chunk(self._writer, internals, block, a, b),
                            'a chunk')
            return
        add = self._writer.add_message
        for log, _n, cid, data, pub, seq in pending:
            try:
                add(channel_id=cid, log_time=log, data=data, publish_time=pub, sequence=seq)
            except OSError as exc:
                raise self._fail(exc, f'a message on {self._topics[cid].name}') from None
        self._guard(self._writer.flush, 'a chunk')

    def flush(self) -> None:
        """Close the chunk in progress and write it out now."""
        with self._lock:
            self._check_open()
            self._close_chunk()

    def flush_if_due(self) -> None:
        """:meth:`flush` if the open chunk is older than ``chunk_interval_s``."""
        with self._lock:
            if self._failed is not None or self._closed:
                return
            if time.monotonic() - self._chunk_opened >= self._chunk_interval_s:
                self._close_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP Metadata record (string keys and values).

        The name ``rosbag2`` is reserved: :meth:`close` writes that record.

        :raises BagWriteError: if a value is not a string, or the write fails.
        """
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            msg = f'metadata {name!r}: keys and values must be strings, not for {bad!r}'
            raise BagWriteError(msg)
        if name == ROSBAG2_RECORD_NAME:
            msg = f'metadata name {ROSBAG2_RECORD_NAME!r} is reserved for rosbag2'
            raise BagWriteError(msg)
        with self._lock:
            self._guard(lambda: self._writer.add_metadata(name=name, data=dict(data)),
                        f'metadata {name!r}')

    def add_run_record(self, record: Mapping[str, object]) -> None:
        """Store the run record (parameters, command line, versions) as MCAP metadata.

        Values that are not strings are stored as JSON.
        """
        data = {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                for k, v in record.items()}
        self.add_metadata(RUN_RECORD_NAME, data)

    def add_attachment(self, name: str, media_type: str, data: bytes, *,
                       log_time_ns: int = 0, create_time_ns: int = 0) -> None:
        """Write an MCAP Attachment record (e.g. the URDF or a config file)."""
        with self._lock:
            self._guard(lambda: self._writer.add_attachment(
                create_time=create_time_ns, log_time=log_time_ns, name=name,
                media_type=media_type, data=data), f'attachment {name!r}')

    def set_custom_data(self, key: str, value: str) -> None:
        """Set a ``custom_data`` entry of metadata.yaml."""
        if not isinstance(key, str) or not isinstance(value, str):
            msg = f'custom_data must map strings to strings, got {key!r}: {value!r}'
            raise BagWriteError(msg)
        with self._lock:
            self._custom_data[key] = value

    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        with self._lock:
            return {self._topics[c].name: n for c, n in self._counts.items()}

    def bag_metadata(self) -> BagMetadata:
        """The metadata.yaml content for what was written so far."""
        start = self._min_ns if self._min_ns is not None else 0
        end = self._max_ns if self._max_ns is not None else start
        topics = tuple(
            TopicMetadata(
                name=t.name, type_name=t.type_name, message_count=self._counts[cid],
                serialization_format=t.serialization_format,
                offered_qos_profiles=t.offered_qos_profiles,
                type_description_hash=t.type_description_hash)
            for cid, t in self._topics.items())
        return BagMetadata(
            relative_file_paths=(self.mcap_path.name,),
            starting_time_ns=start, duration_ns=end - start,
            message_count=sum(self._counts.values()), topics=topics,
            custom_data=dict(self._custom_data))

    def close(self) -> None:
        """Finish the MCAP file (``rosbag2`` record, summary) and write metadata.yaml.

        After a failed write this only releases the file (the error was already raised).
        """
        with self._lock:
            if self._closed:
                return
            if self._failed is not None:
                self._closed = True
                self._file.close()
                return
            meta = self.bag_metadata()
            try:
                self._close_chunk()
                self._guard(lambda: self._writer.add_metadata(
                    name=ROSBAG2_RECORD_NAME,
                    data={'serialized_metadata': meta.serialized()}), 'the rosbag2 record')
                self._guard(self._writer.finish, 'the summary')
                self._guard(self._file.fsync, 'the file')
                tmp = self.path / 'metadata.yaml.tmp'
                self._guard(lambda: tmp.write_text(meta.file_text(), encoding='utf-8'),
                            'metadata.yaml')
                self._guard(lambda: os.replace(tmp, self.path / 'metadata.yaml'),
                            'metadata.yaml')
            finally:
                self._closed = True
                self._file.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
