"""ROS 1 bag files (v2.0), read with rosbags' rosbag1 pieces.

An intact bag is read through its index (rosbags ``Reader``: connections, chunk infos, per-connection
index entries), chunk by chunk in log-time order, with a few decompressed chunks cached; a chunk that
fails to decompress or parse is reported and skipped. Which chunks are loaded when is worked out from the
index first, so that a ``Prefetcher`` loads them ahead on worker threads. A bag whose index is damaged or
missing (truncated, recorder killed) is scanned record by record from the start with rosbags' record
``Header`` parser, yielding the messages of every complete chunk; its topic counts come from the Index Data
records after each chunk, so that it is decompressed once, not twice. Message bytes are handed on as views into the
decompressed chunk (no copy); deserialisation is rosbags' ``deserialize_ros1``.
"""

from __future__ import annotations

import bz2
import os
import struct
from collections import OrderedDict
from collections.abc import Iterator
from heapq import merge
from io import BytesIO
from pathlib import Path

import lz4.frame
from rosbags.rosbag1.reader import (
    Chunk,
    Connection,
    Header,
    IndexData,
    Reader,
    ReaderError,
    RecordType,
    decompressors,
    normalize,
    read_bytes,
    read_uint32,
)

from pipeline.errors import DamageError, RecordingError
from pipeline.readers._base import (
    MAX_CHUNK_BYTES,
    ZERO_SLACK,
    Channel,
    Damage,
    TimedRaw,
    decompress_lz4,
    ordered_by_log_time,
    seconds,
    truncation_problem,
    zero_tail_start,
)
from pipeline.readers._prefetch import Prefetcher
from pipeline.readers._typestores import ROS1, Definition, normalized_msgtype

MAGIC = b"#ROSBAG V2.0\n"
CHUNK_CACHE_SIZE = 3  # decompressed chunks kept, in case neighbouring chunks overlap in time

# What rosbags' record parsers (Header.read, read_uint32, read_bytes, Header.get_*) raise on damaged bytes:
# ReaderError, UnicodeDecodeError for a field name, ValueError for an unknown record op; OSError: unreadable.
RECORD_ERRORS = (ReaderError, ValueError, OSError)
# What rosbags' Reader.open raises on a damaged index: it also asserts on index records and indexes short
# buffers. Caught around that call only.
OPEN_ERRORS = (*RECORD_ERRORS, AssertionError, struct.error, KeyError, IndexError)
# armpipe's own checks raise DamageError; anything else (a bug) is not reported as damage.
DAMAGE_ERRORS = (DamageError, *RECORD_ERRORS)
# Problems at open that no scan can get around.
_FATAL_OPEN_PROBLEMS = ("magic is invalid", "is not supported", "encryption")


def _reason(err: BaseException) -> str:
    text = str(err.args[0]) if err.args else ""
    return text.splitlines()[0] if text else type(err).__name__


def _records(data: bytes) -> Iterator[tuple[Header, int, int]]:
    """(header, data offset, data length) of each record inside a decompressed chunk."""
    bio = BytesIO(data)
    size = len(data)
    while bio.tell() < size:
        header = Header.read(bio)
        length = read_uint32(bio)
        offset = bio.tell()
        if offset + length > size:
            raise DamageError(f"record data runs past the chunk end ({offset + length} > {size})")
        bio.seek(length, os.SEEK_CUR)
        yield header, offset, length


def _connection(header: Header, data: bytes) -> tuple[int, Channel]:
    """A connection record (its header names the topic; its data is a header of type fields)."""
    fields = Header.read(BytesIO(len(data).to_bytes(4, "little") + data))
    msgtype = normalized_msgtype(fields.get_string("type"))
    definition = Definition(msgtype, fields.get_string("message_definition"), "msg")
    return header.get_uint32("conn"), Channel(normalize(header.get_string("topic")), msgtype, ROS1, 0, definition)


class Ros1BagSource:
    """One ROS 1 bag."""

    def __init__(self, path: Path, damage: Damage) -> None:
        self.path = path
        self._damage = damage
        self._loaders: set[Prefetcher] = set()
        self._reader: Reader | None = Reader(path)
        try:
            self._reader.open()
        except OPEN_ERRORS as err:
            reason = _reason(err)
            if any(text in reason for text in _FATAL_OPEN_PROBLEMS):
                raise RecordingError(f"cannot read ROS 1 bag ({reason})", path=path) from None
            cause = "never written" if "not indexed" in reason else "truncated or damaged"
            damage.note(f"{path.name}: bag index unreadable ({cause}): scanning its records sequentially")
            self._reader = None
        self._scanned: list[Channel] | None = None
        self._connections = self._described_connections() if self._reader is not None else []
        if self._reader is not None and self._reader.chunk_infos and damage.start_ns is None:
            damage.start_ns = self._reader.start_time

    def _described_connections(self) -> list[Connection]:
        """The index's connections, one per id: the first record of an id is kept and a later one that describes
        it differently is said (rosbags keeps both, and its topic would take the other's messages: joint states
        read as images). Messages the chunk infos count on an id that no connection record describes are lost,
        and said."""
        reader = self._reader
        if reader is None:
            return []
        first: dict[int, Connection] = {}
        for connection in reader.connections:
            kept = first.setdefault(connection.id, connection)
            if kept is not connection:
                self._note_redefinition(
                    connection.id, (kept.topic, kept.msgtype), (connection.topic, connection.msgtype)
                )
        orphans: dict[int, int] = {}
        for chunk_info in reader.chunk_infos:
            for conn, count in chunk_info.connection_counts.items():
                if conn not in first:
                    orphans[conn] = orphans.get(conn, 0) + count
        for conn, count in sorted(orphans.items()):
            self._damage.lost(
                f"{self.path.name}: {count} messages on connection {conn} cannot be read: no connection record "
                "in the bag's index describes it"
            )
        return list(first.values())

    def _note_redefinition(self, conn: int, kept: tuple[str, str], other: tuple[str, str]) -> None:
        if kept != other:
            self._damage.note(
                f"{self.path.name}: connection {conn} is described twice, as {kept[0]} ({kept[1]}) and as "
                f"{other[0]} ({other[1]}): its messages are read as the first"
            )

    def _describe(self, found: dict[int, Channel], conn: int, channel: Channel) -> None:
        """A connection record met by the scan: the first of its id is kept, a differing later one said."""
        kept = found.setdefault(conn, channel)
        if kept is not channel:
            self._note_redefinition(conn, (kept.topic, kept.msgtype), (channel.topic, channel.msgtype))

    # -- topics --------------------------------------------------------------------------------------
    def channels(self) -> list[Channel]:
        if self._reader is None:
            if self._scanned is None:
                self._scanned = self._count_from_index_data()
            if self._scanned is None:
                found: dict[int, Channel] = {}
                counts: dict[int, int] = {}
                for batch in self._scan(None, found, counts):
                    del batch
                self._scanned = [
                    Channel(c.topic, c.msgtype, c.serialization, counts.get(cid, 0), c.definition)
                    for cid, c in found.items()
                ]
            return self._scanned
        reader = self._reader
        return [
            Channel(
                c.topic,
                c.msgtype,
                ROS1,
                len(reader.indexes.get(c.id, ())),
                Definition(c.msgtype, c.msgdef.data, "msg"),
            )
            for c in self._connections
        ]

    def _count_from_index_data(self) -> list[Channel] | None:
        """The connections and their message counts of a bag without a readable index, from the Index Data
        records a writer puts after each chunk (one per connection in it, with its message count), in one
        pass that skips over the chunks: a killed recorder's bag is then decompressed once, not twice.

        A chunk is decompressed only where its Index Data cannot do: the first chunk, a chunk whose Index Data
        names a connection not described yet (connection records sit in the chunk of their first message),
        a chunk with none after it, and the last chunk (nothing marks the end of a bag without its index, so
        its Index Data may be cut short): those without Index Data to trust are counted from their records.
        Damage is not reported here (the scan for the messages reports it). None when the first two chunks
        have no Index Data, or when nothing is readable: the caller then counts by scanning everything."""
        size = self.path.stat().st_size
        found: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        chunks = 0
        indexed = False
        pending: tuple[Header, int, int] | None = None  # (header, data offset, data length) of the last chunk
        pending_counts: dict[int, int] = {}

        with self.path.open("rb") as bio:

            def settle(trust_index: bool = True) -> None:
                nonlocal pending
                if pending is None:
                    return
                header, pos, length = pending
                pending = None
                if not trust_index:
                    pending_counts.clear()
                if pending_counts and chunks > 1 and all(conn in found for conn in pending_counts):
                    for conn, n in pending_counts.items():
                        counts[conn] = counts.get(conn, 0) + n
                    pending_counts.clear()
                    return
                try:
                    data = os.pread(bio.fileno(), length, pos)
                    limit = min(_declared_size(header), MAX_CHUNK_BYTES)
                    data = bounded_decompress(header.get_string("compression"), data, limit)
                    view = memoryview(data)
                    for record, start, record_length in _records(data):
                        record_op = record.get_uint8("op")
                        if record_op == RecordType.CONNECTION:
                            conn, channel = _connection(record, bytes(view[start : start + record_length]))
                            found.setdefault(conn, channel)
                        elif record_op == RecordType.MSGDATA and not pending_counts:
                            conn = record.get_uint32("conn")
                            counts[conn] = counts.get(conn, 0) + 1
                except DAMAGE_ERRORS:  # damaged (bounded_decompress raises DamageError): the scan reports it
                    pass
                for conn, n in pending_counts.items():
                    counts[conn] = counts.get(conn, 0) + n
                pending_counts.clear()

            try:
                bio.readline()  # magic, checked when the file was opened
                Header.read(bio, RecordType.BAGHEADER)
                bio.seek(read_uint32(bio), os.SEEK_CUR)
                zero_from = zero_tail_start(bio.fileno(), size)
                while bio.tell() < min(size, zero_from):
                    header = Header.read(bio)
                    op = header.get_uint8("op")
                    length = read_uint32(bio)
                    pos = bio.tell()
                    if pos + length > size or (zero_from < size and pos + length > zero_from + ZERO_SLACK):
                        break  # a record cut by the end of the file or by its zero tail
                    if op == RecordType.CHUNK:
                        settle()
                        chunks += 1
                        if chunks > 2 and not indexed:
                            return None
                        pending = (header, pos, length)
                    elif op == RecordType.IDXDATA and pending is not None:
                        indexed = True
                        conn = header.get_uint32("conn")
                        pending_counts[conn] = pending_counts.get(conn, 0) + header.get_uint32("count")
                    elif op == RecordType.CONNECTION:
                        conn, channel = _connection(header, read_bytes(bio, length))
                        found.setdefault(conn, channel)
                        continue
                    bio.seek(pos + length)
            except DAMAGE_ERRORS:
                pass  # what follows is not records: what came before is counted, the scan reports the rest
            settle(trust_index=False)
        if chunks > 1 and not indexed:
            return None
        if not any(counts.get(conn) for conn in found):
            return None  # nothing readable: the scan says why (Recording.topics raises)
        return [
            Channel(c.topic, c.msgtype, c.serialization, counts.get(cid, 0), c.definition) for cid, c in found.items()
        ]

    # -- reading -------------------------------------------------------------------------------------
    def raw(self, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        if self._reader is None:
            return ordered_by_log_time(self._scan(topics, {}, {}), self._note_disorder)
        return self._indexed(self._reader, topics)

    def _note_disorder(self) -> None:
        self._damage.note(f"{self.path.name}: without an index, log-time order is only approximate")

    def _indexed(self, reader: Reader, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        topic_by_conn = {c.id: c.topic for c in self._connections}
        wanted = [c for c in self._connections if topics is None or c.topic in topics]
        if not wanted:
            return
        bio = reader.bio
        if bio is None:
            raise RecordingError("bag is closed", path=self.path)
        entries = list(merge(*(reader.indexes[c.id] for c in wanted)))
        loads, plan = _chunk_schedule(entries)
        fd = bio.fileno()
        loader = Prefetcher(
            loads, lambda pos: _read_chunk(fd, reader.chunks[pos]), lambda pos: reader.chunks[pos].datasize
        )
        self._loaders.add(loader)
        try:
            yield from self._messages(reader, loader, entries, plan, topic_by_conn)
        finally:
            loader.close()
            self._loaders.discard(loader)

    def _messages(
        self,
        reader: Reader,
        loader: Prefetcher,
        entries: list[IndexData],
        plan: list[tuple[int, int]],
        topic_by_conn: dict[int, str],
    ) -> Iterator[TimedRaw]:
        chunks: dict[int, tuple[BytesIO, memoryview] | None] = {}  # the cache of ``plan``; None: damaged
        damaged: set[int] = set()
        for entry, (load, evicted) in zip(entries, plan, strict=True):
            pos = entry.chunk_pos
            if load >= 0:
                chunks.pop(evicted, None)
                chunks[pos] = None if pos in damaged else self._load_chunk(reader, loader, load, pos)
                if chunks[pos] is None:
                    damaged.add(pos)
            chunk = chunks[pos]
            if chunk is None:
                continue
            chunk_io, view = chunk
            try:
                chunk_io.seek(entry.offset)
                while True:
                    header = Header.read(chunk_io)
                    op = header.get_uint8("op")
                    length = read_uint32(chunk_io)
                    if op != RecordType.CONNECTION:
                        break
                    chunk_io.seek(length, os.SEEK_CUR)
                if op != RecordType.MSGDATA:
                    raise DamageError("index entry does not point at message data")
                start = chunk_io.tell()
                if start + length > len(view):
                    raise DamageError("message data runs past the chunk end")
                conn = header.get_uint32("conn")
                topic = topic_by_conn.get(conn)
                if topic is None:
                    raise DamageError(f"message on connection {conn}, which the index does not describe")
            except DAMAGE_ERRORS as err:
                self._damage.lost(
                    f"{self.path.name}: message at log time {seconds(entry.time, self._damage.start_ns):.3f} s "
                    f"in the chunk at byte {entry.chunk_pos} is damaged ({_reason(err)}): skipped"
                )
                continue
            yield entry.time, topic, view[start : start + length]

    def _load_chunk(self, reader: Reader, loader: Prefetcher, i: int, pos: int) -> tuple[BytesIO, memoryview] | None:
        try:
            data = loader.get(i)
        except DAMAGE_ERRORS as err:  # bounded_decompress turns lz4's and bz2's own errors into DamageError
            chunk_info = next((ci for ci in reader.chunk_infos if ci.pos == pos), None)
            count = sum(chunk_info.connection_counts.values()) if chunk_info else "its"
            span = (
                f" (log time {seconds(chunk_info.start_time, self._damage.start_ns):.1f}-"
                f"{seconds(chunk_info.end_time, self._damage.start_ns):.1f} s)"
                if chunk_info
                else ""
            )
            self._damage.lost(
                f"{self.path.name}: chunk at byte {pos}{span} is damaged ({_reason(err)}): "
                f"its {count} messages are lost"
            )
            return None
        return BytesIO(data), memoryview(data)

    def _scan(
        self, topics: frozenset[str] | None, found: dict[int, Channel], counts: dict[int, int]
    ) -> Iterator[list[TimedRaw]]:
        """Every message of every complete chunk, in file order, one list per chunk."""
        size = self.path.stat().st_size
        read = 0
        last_log_time: int | None = None
        with self.path.open("rb") as bio:
            try:
                bio.readline()  # magic, checked when the file was opened
                Header.read(bio, RecordType.BAGHEADER)
                bio.seek(read_uint32(bio), os.SEEK_CUR)
            except DAMAGE_ERRORS as err:
                raise RecordingError(f"ROS 1 bag header unreadable ({_reason(err)})", path=self.path) from None
            zero_from = zero_tail_start(bio.fileno(), size)
            while bio.tell() < size:
                offset = bio.tell()
                try:
                    if offset >= zero_from:
                        raise DamageError(f"zero-filled from byte {zero_from} to the end: no records there")
                    header = Header.read(bio)
                    op = header.get_uint8("op")
                    data = read_bytes(bio, read_uint32(bio))
                    if zero_from < size and bio.tell() > zero_from + ZERO_SLACK:
                        raise DamageError("a record cut by the zero tail")
                    if op == RecordType.CHUNK:
                        # the chunk header's own size bounds its output (and MAX_CHUNK_BYTES any size)
                        limit = min(_declared_size(header), MAX_CHUNK_BYTES)
                        data = bounded_decompress(header.get_string("compression"), data, limit)
                except DAMAGE_ERRORS as err:  # short reads, garbage headers, decompressor errors
                    reason = _reason(err)
                    if bio.tell() > zero_from:  # a record cut by the zero tail: name the cause, not its symptom
                        reason = f"zero-filled from byte {zero_from} to the end: no records there"
                    self._damage.lost(
                        truncation_problem(
                            self._damage, self.path.name, f"byte {offset} of {size}", reason, read, last_log_time
                        )
                    )
                    return
                if op == RecordType.CONNECTION:
                    conn, channel = _connection(header, data)
                    self._describe(found, conn, channel)
                    continue
                if op != RecordType.CHUNK:
                    continue  # index data, chunk info: the index this scan replaces
                view = memoryview(data)
                batch: list[TimedRaw] = []
                try:
                    for record, start, length in _records(data):
                        record_op = record.get_uint8("op")
                        if record_op == RecordType.CONNECTION:
                            conn, channel = _connection(record, bytes(view[start : start + length]))
                            self._describe(found, conn, channel)
                        elif record_op == RecordType.MSGDATA:
                            conn = record.get_uint32("conn")
                            channel = found.get(conn)
                            if channel is None:
                                raise DamageError(f"message on connection {conn} before its connection record")
                            log_time = record.get_time("time")
                            read += 1
                            counts[conn] = counts.get(conn, 0) + 1
                            if self._damage.start_ns is None:
                                self._damage.start_ns = log_time
                            last_log_time = log_time if last_log_time is None else max(last_log_time, log_time)
                            if topics is None or channel.topic in topics:
                                batch.append((log_time, channel.topic, view[start : start + length]))
                except DAMAGE_ERRORS as err:
                    self._damage.lost(
                        f"{self.path.name}: chunk at byte {offset} is damaged ({_reason(err)}): "
                        "the rest of its messages are lost"
                    )
                if batch:
                    yield batch

    def close(self) -> None:
        for loader in list(self._loaders):  # readers abandoned unfinished: stop their threads first
            loader.close()
        if self._reader is not None and self._reader.bio is not None:
            self._reader.close()


def is_ros1_bag(head: bytes) -> bool:
    return head.startswith(MAGIC)


def _chunk_schedule(entries: list[IndexData]) -> tuple[list[int], list[tuple[int, int]]]:
    """Which chunks reading ``entries`` loads, in order, keeping the last ``CHUNK_CACHE_SIZE`` loaded
    (neighbouring chunks may overlap in time); decided before reading so that a prefetcher can load
    them ahead. Per entry: (the index of the load it triggers, or -1; the chunk that load evicts, or -1).
    """
    cache: OrderedDict[int, None] = OrderedDict()
    loads: list[int] = []
    plan: list[tuple[int, int]] = []
    for entry in entries:
        if entry.chunk_pos in cache:
            plan.append((-1, -1))
            continue
        cache[entry.chunk_pos] = None
        evicted = cache.popitem(last=False)[0] if len(cache) > CHUNK_CACHE_SIZE else -1
        plan.append((len(loads), evicted))
        loads.append(entry.chunk_pos)
    return loads, plan


def _read_chunk(fd: int, chunk: Chunk) -> bytes:
    """A chunk's decompressed records, read with pread (no shared file position: safe on any thread)."""
    data = os.pread(fd, chunk.datasize, chunk.datapos)
    if len(data) < chunk.datasize:
        raise DamageError("chunk runs past the end of the file")
    return bounded_decompress(_COMPRESSION_OF.get(chunk.decompressor, "?"), data)


_COMPRESSION_OF = {function: name for name, function in decompressors.items()}


def _declared_size(header: Header) -> int:
    """A chunk header's uncompressed ``size`` (MAX_CHUNK_BYTES when the field is missing or unreadable)."""
    try:
        return header.get_uint32("size")
    except ReaderError:
        return MAX_CHUNK_BYTES


def bounded_decompress(compression: str, data: bytes, limit: int = MAX_CHUNK_BYTES) -> bytes:
    """A chunk's data decompressed (``none``, ``bz2`` or ``lz4``, as rosbags' ``decompressors``), at most one
    byte past ``limit``: more is refused as damage, so a small chunk of compressed zeros (a decompression
    bomb) cannot exhaust memory; rosbags' own decompressors have no bound."""
    if compression == "none":
        return data
    if compression == "bz2":
        try:
            out = bz2.BZ2Decompressor().decompress(data, max_length=limit + 1)
        except (OSError, EOFError) as err:  # bz2's errors for a bad or short stream
            raise DamageError(f"bz2: {err}") from None
    elif compression == "lz4":
        try:
            declared = lz4.frame.get_frame_info(data)["content_size"]
            if declared > limit:  # refused before any of it is decompressed
                raise DamageError(f"chunk's lz4 frame declares {declared} bytes, more than {limit >> 20} MiB")
            out = decompress_lz4(data, limit)
        except RuntimeError as err:  # python-lz4's one error type for a bad frame
            raise DamageError(f"lz4: {err}") from None
    else:
        raise DamageError(f"chunk compression {compression!r} is not supported")
    if len(out) > limit:
        raise DamageError(f"chunk decompresses to more than {limit >> 20} MiB")
    return out
