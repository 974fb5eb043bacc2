"""MCAP storage files (ROS 2 CDR or ROS 1 messages), read with the ``mcap`` package.

Indexed files are read chunk by chunk from the summary's chunk index, merged by log time (like mcap's
own log-time-order reader, which stays at a few chunks of memory), with chunk CRCs checked: a damaged
chunk is reported and skipped. Chunks are loaded ahead on worker threads, their messages as views of the
decompressed chunk (``_mcap_chunks``). Files whose summary cannot be read (truncated, never finalised) or
indexes no chunk are read sequentially, record by record up to the Data End record or the damage (each
record bounded by its own length, so fields a newer writer appends are skipped); log-time order is then
restored chunk by chunk (see ``ordered_by_log_time``). Their topic counts come from the Message Index records a
writer puts after each chunk (a recorder killed before its summary leaves those), so such a file is
decompressed once, not twice; only a file without them is counted by decompressing every chunk. A file
whose tail is zeros (what power loss leaves behind a preallocated file) is recognised by one backwards pass
over the zeros, not parsed as millions of 9-byte records.

The spec lets a summary index chunks without repeating their Channel or Schema records (the conformance
suite writes such files); the missing ones are then read from the data section, in file order up to the
last one needed (all of it when nothing says which channels there are).

``mcap``'s ``iter_messages(log_time_order=False)`` is avoided on purpose: it decompresses every chunk
before the first message (GBs for a large file).
"""

from __future__ import annotations

import dataclasses
import os
import struct
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from heapq import merge
from operator import itemgetter
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import ChunkIndex, Header, MessageIndex, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding

from pipeline.errors import DamageError, RecordingError
from pipeline.readers._base import (
    ZERO_SLACK,
    Channel,
    Damage,
    TimedRaw,
    ordered_by_log_time,
    seconds,
    truncation_problem,
    zero_tail_start,
)
from pipeline.readers._mcap_chunks import (
    MESSAGE_FIXED,
    OPCODE_CHANNEL,
    OPCODE_CHUNK,
    OPCODE_MESSAGE,
    OPCODE_MESSAGE_INDEX,
    OPCODE_SCHEMA,
    RECORD_PREFIX,
    ChunkMessage,
    chunk_data,
    chunk_loader,
    chunk_records,
    message_index_count,
    parse_definition,
)
from pipeline.readers._prefetch import LOADER_THREADS, PREFETCH_BYTES, Prefetcher
from pipeline.readers._typestores import CDR, ROS1, Definition, normalized_msgtype

MAGIC = b"\x89MCAP0\r\n"

# What the mcap package raises on a damaged file: its own errors, short reads, bad lengths and garbage
# parsed as strings, numbers or enum values. Caught around its calls only; armpipe's own checks raise
# DamageError, and anything else (a bug) is not reported as damage.
MCAP_ERRORS = (McapError, struct.error, ValueError, EOFError, OSError, KeyError, IndexError)
# What reading the data section with armpipe's own parser raises on damage (OSError: the file cannot be read).
READ_ERRORS = (DamageError, OSError)

_DEFINITION_FORMATS = {SchemaEncoding.ROS2: "msg", SchemaEncoding.ROS1: "msg", SchemaEncoding.ROS2IDL: "idl"}


OPCODE_FOOTER = 0x02
OPCODE_DATA_END = 0x0F

# What one step of a sequential read gives: the records of one chunk, or one record outside chunks.
Group = list[Schema | McapChannel | ChunkMessage]
SEQUENTIAL_AHEAD_CHUNKS = 6  # chunks decompressed ahead of the consumer on the sequential path (and <= PREFETCH_BYTES)


def _chunk_group(content: memoryview) -> Group:
    """A chunk record's content decompressed, CRC-checked and split into its records (on a loader thread)."""
    return chunk_records(memoryview(chunk_data(content)))


def _reason(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return text or type(err).__name__


class _IndexCount(NamedTuple):
    """What a Message Index record says: ``count`` messages of ``channel_id`` in the chunk before it."""

    channel_id: int
    count: int


class _Cut(Exception):
    """The sequential read cannot go on at ``offset`` (the file ends, or what follows is not records)."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


def _channel(channel: McapChannel, schema: Schema | None, count: int) -> Channel:
    msgtype = normalized_msgtype(schema.name) if schema is not None else ""
    fmt = _DEFINITION_FORMATS.get(schema.encoding, "") if schema is not None else ""
    definition = None
    if schema is not None and fmt:
        definition = Definition(msgtype, schema.data.decode("utf-8", errors="replace"), fmt)
    serialization = ROS1 if channel.message_encoding == MessageEncoding.ROS1 else channel.message_encoding
    return Channel(channel.topic, msgtype, serialization, count, definition)


class McapSource:
    """One MCAP file."""

    def __init__(self, path: Path, damage: Damage) -> None:
        self.path = path
        self._damage = damage
        self._file = path.open("rb")
        self._data_counts: dict[int, int] | None = None  # per channel, when a pass over the data counted them
        try:
            self._size = os.fstat(self._file.fileno()).st_size
            self.header = self._read_header()
            self._summary = self._read_summary()
        except BaseException:
            self._file.close()
            raise
        self._scanned: list[Channel] | None = None
        self._loaders: set[Prefetcher] = set()

    # -- opening -------------------------------------------------------------------------------------
    def _read_header(self) -> Header:
        self._file.seek(0)
        try:
            header = next(StreamReader(self._file, record_size_limit=self._size).records, None)
        except MCAP_ERRORS as err:
            raise RecordingError(f"not a readable MCAP file ({_reason(err)})", path=self.path) from None
        if not isinstance(header, Header):
            raise RecordingError("not a readable MCAP file (no header record)", path=self.path)
        return header

    def _read_summary(self) -> Summary | None:
        """The summary when it is intact and indexes chunks, else None (then the file is read sequentially)."""
        self._file.seek(0)
        try:
            summary = SeekingReader(self._file, record_size_limit=self._size).get_summary()
        except MCAP_ERRORS as err:
            del err  # its text (a bogus record length, a bad magic) says nothing more to a user
            self._damage.note(
                f"{self.path.name}: no intact MCAP index (file truncated or never finalised): reading it sequentially"
            )
            return None
        if summary is None or not summary.chunk_indexes:
            return None
        if any(ci.chunk_start_offset + ci.chunk_length > self._size for ci in summary.chunk_indexes):
            self._damage.note(f"{self.path.name}: MCAP index points past the end of the file: reading it sequentially")
            return None
        summary.chunk_indexes = self._checked_chunk_times(summary.chunk_indexes)
        if self._damage.start_ns is None:
            self._damage.start_ns = min(ci.message_start_time for ci in summary.chunk_indexes)
        self._complete_summary(summary)
        return summary

    def _checked_chunk_times(self, chunk_indexes: list[ChunkIndex]) -> list[ChunkIndex]:
        """The chunk indexes with the log-time span each chunk record gives itself. The chunks are merged in the
        order of their start times, so an index that claims a later start than its chunk's would put that chunk's
        messages after later ones (header stamps going backwards, frames without depth): where the two disagree
        the chunk's own figures are used, and said. One read of 25 bytes per chunk."""
        fd = self._file.fileno()
        checked: list[ChunkIndex] = []
        wrong: list[str] = []
        for ci in chunk_indexes:
            head = os.pread(fd, RECORD_PREFIX.size + 16, ci.chunk_start_offset)
            if len(head) == RECORD_PREFIX.size + 16 and head[0] == OPCODE_CHUNK:
                start, end = struct.unpack_from("<QQ", head, RECORD_PREFIX.size)
                if (start, end) != (ci.message_start_time, ci.message_end_time) and start <= end:
                    wrong.append(f"byte {ci.chunk_start_offset}")
                    ci = dataclasses.replace(ci, message_start_time=start, message_end_time=end)
            checked.append(ci)  # a chunk that is not one where the index says: reported when it is read
        if wrong:
            self._damage.note(
                f"{self.path.name}: the chunk index gives {len(wrong)} chunks log times that are not their own "
                f"(the chunks at {', '.join(wrong[:3])}{', ...' if len(wrong) > 3 else ''}): "
                "using the chunks' own start and end times"
            )
        return checked

    def _complete_summary(self, summary: Summary) -> None:
        """Adds to ``summary`` the Channel and Schema records it lacks, from the data section.

        Which channels exist is said by the statistics' per-channel counts and the chunk indexes' message
        index offsets; a summary that repeats no channel and has neither is read through to the end of the
        data section (counting the messages on the way, so that counting them needs no second pass).
        """
        named = {cid for ci in summary.chunk_indexes for cid in ci.message_index_offsets}
        if summary.statistics is not None:
            named |= {cid for cid, n in summary.statistics.channel_message_counts.items() if n}
        unknown = not summary.channels and not named
        missing = named - set(summary.channels)
        if (
            not unknown
            and not missing
            and all(not c.schema_id or c.schema_id in summary.schemas for c in summary.channels.values())
        ):
            return
        counts: dict[int, int] = {}
        complete = False
        try:
            for group in self._record_groups():
                for item in group:
                    if isinstance(item, tuple):
                        counts[item[1]] = counts.get(item[1], 0) + 1
                    elif isinstance(item, Schema):
                        summary.schemas.setdefault(item.id, item)
                    else:
                        summary.channels.setdefault(item.id, item)
                if (
                    not unknown
                    and named <= set(summary.channels)
                    and all(not c.schema_id or c.schema_id in summary.schemas for c in summary.channels.values())
                ):
                    break
            else:
                complete = True
        except (_Cut, *READ_ERRORS):
            pass  # the read through the index reports damage where it finds it
        if complete:
            self._data_counts = counts
        lost = named - set(summary.channels)
        if lost:
            stats = summary.statistics.channel_message_counts if summary.statistics is not None else {}
            count = sum(stats.get(cid, 0) for cid in lost)
            self._damage.lost(
                f"{self.path.name}: {count or 'the'} messages on channel ids {', '.join(map(str, sorted(lost)))} "
                "cannot be read: their Channel record is in neither the summary nor the data section"
            )

    @property
    def profile(self) -> str:
        """'ros1' or 'ros2' from the header, else guessed from the channels' message encodings."""
        if self.header.profile in (Profile.ROS1, Profile.ROS2):
            return self.header.profile
        encodings = {channel.serialization for channel in self.channels()}
        if encodings and encodings <= {ROS1}:
            return Profile.ROS1
        if not encodings or CDR in encodings:
            return Profile.ROS2
        raise RecordingError(
            f"MCAP file holds no ROS messages (message encodings: {', '.join(sorted(encodings))})", path=self.path
        )

    # -- topics --------------------------------------------------------------------------------------
    def channels(self) -> list[Channel]:
        if self._summary is None:
            if self._scanned is None:
                self._scanned = self._count_by_scanning()
            return self._scanned
        summary = self._summary
        counts = self._message_counts(summary)
        return [
            _channel(channel, summary.schemas.get(channel.schema_id), counts.get(channel.id, 0))
            for channel in summary.channels.values()
        ]

    def _message_counts(self, summary: Summary) -> dict[int, int]:
        """Per channel id: from the chunks' message indexes when every chunk has them (a Statistics record is
        checked against them, not believed: its counts would be reported as fact downstream), else from the
        Statistics record, else by reading the chunks."""
        indexed = self._indexed_counts(summary)
        if summary.statistics is not None:
            claimed = {cid: n for cid, n in summary.statistics.channel_message_counts.items() if n}
            if indexed is None or indexed == claimed:
                return dict(summary.statistics.channel_message_counts)
            topic = {cid: channel.topic for cid, channel in summary.channels.items()}
            differing = ", ".join(
                f"{topic.get(cid, f'channel {cid}')} {claimed.get(cid, 0)} -> {indexed.get(cid, 0)}"
                for cid in sorted(set(claimed) | set(indexed))
                if claimed.get(cid, 0) != indexed.get(cid, 0)
            )
            self._damage.note(
                f"{self.path.name}: the Statistics record's message counts are not what its chunks' message "
                f"indexes list ({differing}): counting the indexes"
            )
            return indexed
        if self._data_counts is not None:
            return dict(self._data_counts)
        if indexed is not None:
            return indexed
        first_channel = {}
        for channel in summary.channels.values():
            first_channel.setdefault(channel.topic, channel.id)
        counts: dict[int, int] = {}
        for _, topic, _ in self._indexed(summary, None):
            counts[first_channel[topic]] = counts.get(first_channel[topic], 0) + 1
        return counts

    def _indexed_counts(self, summary: Summary) -> dict[int, int] | None:
        """Per channel id (those with messages), the messages the Message Index records after each chunk list:
        one read per chunk of the block that follows it. None when a chunk has none or they do not parse."""
        counts: dict[int, int] = {}
        fd = self._file.fileno()
        for chunk_index in summary.chunk_indexes:
            if not chunk_index.message_index_offsets:
                return None
            block_start = chunk_index.chunk_start_offset + chunk_index.chunk_length
            block = memoryview(os.pread(fd, chunk_index.message_index_length, block_start))
            for channel_id, offset in chunk_index.message_index_offsets.items():
                at = offset - block_start
                if at < 0 or at + RECORD_PREFIX.size > len(block):
                    return None
                opcode, length = RECORD_PREFIX.unpack_from(block, at)
                content = block[at + RECORD_PREFIX.size : at + RECORD_PREFIX.size + length]
                if opcode != OPCODE_MESSAGE_INDEX or len(content) < length:
                    return None
                try:
                    indexed_channel, n = message_index_count(content)
                except DamageError:
                    return None
                if indexed_channel != channel_id:
                    return None
                if n:
                    counts[channel_id] = counts.get(channel_id, 0) + n
        return counts

    def _count_by_scanning(self) -> list[Channel]:
        counted = self._count_from_message_indexes()
        if counted is not None:
            return counted
        counts: dict[int, int] = {}
        channels: dict[int, McapChannel] = {}
        schemas: dict[int, Schema] = {}
        for batch in self._sequential_batches(None, channels, schemas, counts):
            del batch
        return [
            _channel(channel, schemas.get(channel.schema_id), counts.get(channel.id, 0))
            for channel in channels.values()
        ]

    def _count_from_message_indexes(self) -> list[Channel] | None:
        """The channels and their message counts of a file without a summary, from the Message Index records
        a writer puts after each chunk, in one pass that skips over the chunks: about the cost of reading
        the file once less (before, every chunk was decompressed to count it, then again to read it).

        A chunk is decompressed only where its index cannot do: the first chunk (where writers put the
        Channel records of channels declared up front, those without messages included), a chunk whose index
        names a channel not described yet, a chunk without a Message Index after it (a writer that indexes
        some chunks only) and the last chunk before a cut (its index may be cut short): those without an
        index to trust are counted from their records. Damage is
        not reported here (reading the messages reports it); a damaged chunk's index still counts, as a
        summary's statistics would. Channels without messages whose Channel record is in a later chunk are
        not listed. None when the first two chunks have no Message Index (a writer that writes none) or when
        nothing is readable before a cut: the caller then counts by reading everything (which reports it)."""
        channels: dict[int, McapChannel] = {}
        schemas: dict[int, Schema] = {}
        counts: dict[int, int] = {}
        chunks = 0
        indexed = False
        pending: tuple[int, int] | None = None  # (offset, end) of the last chunk, until what follows it is seen
        pending_counts: dict[int, int] = {}

        def settle(trust_index: bool = True) -> None:
            nonlocal pending
            if pending is None:
                return
            offset, end = pending
            pending = None
            if not trust_index:  # the last chunk before a cut: its index records may be cut short
                pending_counts.clear()
            unknown = any(cid not in channels for cid in pending_counts)
            if pending_counts and chunks > 1 and not unknown:
                for cid, n in pending_counts.items():
                    counts[cid] = counts.get(cid, 0) + n
                pending_counts.clear()
                return
            try:
                record = memoryview(os.pread(self._file.fileno(), end - offset, offset))
                group = _chunk_group(record[RECORD_PREFIX.size :])
            except READ_ERRORS:  # damaged: the message pass reports it
                group = []
            for item in group:
                if isinstance(item, tuple):
                    if not pending_counts:  # no index after this chunk: count its records
                        counts[item[1]] = counts.get(item[1], 0) + 1
                elif isinstance(item, Schema):
                    schemas.setdefault(item.id, item)
                else:
                    channels.setdefault(item.id, item)
            for cid, n in pending_counts.items():
                counts[cid] = counts.get(cid, 0) + n
            pending_counts.clear()

        zero_from = zero_tail_start(self._file.fileno(), self._size)
        try:
            for item in self._data_records(zero_from, skim=True):
                if isinstance(item, _IndexCount):
                    if pending is not None:
                        indexed = True
                        pending_counts[item.channel_id] = pending_counts.get(item.channel_id, 0) + item.count
                    continue
                if isinstance(item, tuple):  # a chunk
                    settle()
                    chunks += 1
                    if chunks > 2 and not indexed:
                        return None
                    pending = (item[0], item[1])
                    continue
                settle()
                for record in item:
                    if isinstance(record, tuple):
                        counts[record[1]] = counts.get(record[1], 0) + 1
                    elif isinstance(record, Schema):
                        schemas.setdefault(record.id, record)
                    else:
                        channels.setdefault(record.id, record)
        except (_Cut, *READ_ERRORS):
            cut = True  # the file ends early: what came before is counted, reading the messages reports the cut
        else:
            cut = False
        settle(trust_index=not cut)
        if chunks > 1 and not indexed:
            return None
        if cut and not any(counts.get(cid) for cid in channels):
            return None  # nothing readable before the damage: the full scan says so (Recording.topics raises)
        return [
            _channel(channel, schemas.get(channel.schema_id), counts.get(channel.id, 0))
            for channel in channels.values()
        ]

    # -- reading -------------------------------------------------------------------------------------
    def raw(self, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        if self._summary is None:
            batches = self._sequential_batches(topics, {}, {}, {})
            return ordered_by_log_time(batches, self._note_disorder)
        return self._indexed(self._summary, topics)

    def _note_disorder(self) -> None:
        self._damage.note(f"{self.path.name}: without an index, log-time order is only approximate")

    def _indexed(self, summary: Summary, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        topic_by_id = {
            channel.id: channel.topic
            for channel in summary.channels.values()
            if topics is None or channel.topic in topics
        }
        if not topic_by_id:
            return
        chunk_indexes = sorted(
            (
                ci
                for ci in summary.chunk_indexes
                if not ci.message_index_offsets or any(cid in topic_by_id for cid in ci.message_index_offsets)
            ),
            key=lambda ci: (ci.message_start_time, ci.chunk_start_offset),
        )
        loader = chunk_loader(self._file.fileno(), chunk_indexes, frozenset(topic_by_id))
        self._loaders.add(loader)
        try:
            streams = [
                self._chunk_messages(loader, i, ci, topic_by_id, summary.channels) for i, ci in enumerate(chunk_indexes)
            ]
            for log_time, topic, data in merge(*streams, key=itemgetter(0)):
                if topic:
                    yield log_time, topic, data
        finally:
            loader.close()
            self._loaders.discard(loader)

    def _chunk_messages(
        self,
        loader: Prefetcher,
        i: int,
        chunk_index: ChunkIndex,
        topic_by_id: dict[int, str],
        described: dict[int, McapChannel],
    ) -> Iterator[TimedRaw]:
        """A chunk's messages in log-time order; first a placeholder at the chunk's start time, so that
        ``merge`` asks for a chunk only when its turn comes (the loader has it decompressed by then)."""
        yield chunk_index.message_start_time, "", b""
        try:
            messages = loader.get(i)
        except READ_ERRORS as err:  # _mcap_chunks turns the decompressors' own errors into DamageError
            self._damage.lost(
                f"{self.path.name}: chunk at byte {chunk_index.chunk_start_offset} (log time "
                f"{seconds(chunk_index.message_start_time, self._damage.start_ns):.1f}-"
                f"{seconds(chunk_index.message_end_time, self._damage.start_ns):.1f} s) is damaged "
                f"({_reason(err)}): its {self._chunk_message_count(chunk_index)} messages are lost"
            )
            return
        for channel in messages.channels:
            self._check_redefinition(described, channel)
        if messages and messages[0][0] < chunk_index.message_start_time:  # sorted: the chunk's first message
            self._damage.note(
                f"{self.path.name}: the chunk at byte {chunk_index.chunk_start_offset} holds messages from log time "
                f"{seconds(messages[0][0], self._damage.start_ns):.3f} s, before the start its index and record give "
                "it: log-time order around it is only approximate"
            )
        for log_time, channel_id, data in messages:
            yield log_time, topic_by_id[channel_id], data

    def _chunk_message_count(self, chunk_index: ChunkIndex) -> int | str:
        try:
            total = 0
            for offset in chunk_index.message_index_offsets.values():
                self._file.seek(offset)
                record = next(StreamReader(self._file, skip_magic=True, record_size_limit=self._size).records)
                total += len(record.records) if isinstance(record, MessageIndex) else 0
            return total if chunk_index.message_index_offsets else "unknown number of"
        except MCAP_ERRORS:
            return "unknown number of"

    def _record_groups(self, on_damaged_chunk: Callable[[int, memoryview, str], None] | None = None) -> Iterator[Group]:
        """The data section in file order: one list per chunk (its Schema, Channel and Message records;
        messages as ``(log_time, channel_id, payload)``), one single-item list per record outside chunks.

        Ends at the Data End record (or the Footer). Raises ``_Cut`` where the file ends early, where a
        record is not one (opcode 0x00) and where the zero tail begins; a chunk that fails to decompress or
        its CRC check is passed to ``on_damaged_chunk(offset, content, reason)`` and skipped (when it runs into the
        zero tail, the cut is reported instead).

        Chunks are decompressed on two threads a few chunks ahead of the consumer (zstd, lz4 and the CRC
        release the GIL), as the indexed path's loader does: without this, a file with no index (a recorder
        killed before its summary) was read on one core, twice (the topic counts, then the messages). What is
        yielded and raised, and in which order, is what reading chunk after chunk on this thread gives.
        """
        size = self._size
        zero_from = zero_tail_start(self._file.fileno(), size)
        window: deque[tuple[int, int, memoryview, Future[Group]] | Group] = deque()
        window_bytes = 0

        def settle(entry: tuple[int, int, memoryview, Future[Group]] | Group) -> Iterator[Group]:
            if isinstance(entry, list):
                yield entry
                return
            record_offset, end, content, future = entry
            try:
                group = future.result()
            except READ_ERRORS as err:  # _mcap_chunks turns the decompressors' own errors into DamageError
                if zero_from < size and end > zero_from:
                    reason = f"zero-filled from byte {zero_from} to the end: no records there"
                    raise _Cut(record_offset, reason) from None
                if on_damaged_chunk is not None:
                    on_damaged_chunk(record_offset, content, _reason(err))
                return
            yield group

        pool = ThreadPoolExecutor(max_workers=LOADER_THREADS, thread_name_prefix="armpipe-chunk")
        try:
            records = self._data_records(zero_from)
            while True:
                try:
                    item = next(records)
                except StopIteration:
                    break
                except Exception:  # a cut or a damaged record: what came before it is whole, yield that first
                    while window:
                        yield from settle(window.popleft())
                    raise
                if isinstance(item, tuple):
                    record_offset, end, content = item
                    window.append((record_offset, end, content, pool.submit(_chunk_group, content)))
                    window_bytes += len(content)
                else:
                    window.append(item)
                while window and (len(window) > SEQUENTIAL_AHEAD_CHUNKS or window_bytes > PREFETCH_BYTES):
                    entry = window.popleft()
                    if isinstance(entry, tuple):
                        window_bytes -= len(entry[2])
                    yield from settle(entry)
            while window:
                yield from settle(window.popleft())
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _data_records(
        self, zero_from: int, skim: bool = False
    ) -> Iterator[tuple[int, int, memoryview | None] | Group | _IndexCount]:
        """The data section's records in file order, read on this thread: ``(offset, end, content)`` for a
        chunk (not decompressed), a one-item group for any other record; raises ``_Cut`` as
        :meth:`_record_groups` documents. With ``skim``, a chunk's content is skipped, not read (``None``),
        and each Message Index record is given as an ``_IndexCount``."""
        size = self._size
        handle = self._file
        offset = len(MAGIC)
        handle.seek(offset)
        header_done = False
        while True:
            if offset >= zero_from:
                if offset < size:  # (a last record that merely ends in zero bytes is followed by nothing)
                    raise _Cut(offset, f"zero-filled from byte {zero_from} to the end: no records there")
                raise _Cut(offset, "the file ends before its Data End record")
            prefix = handle.read(RECORD_PREFIX.size)
            if len(prefix) < RECORD_PREFIX.size:
                raise _Cut(offset, "the file ends inside a record header")
            opcode, length = RECORD_PREFIX.unpack(prefix)
            end = offset + RECORD_PREFIX.size + length
            if opcode == 0:
                raise _Cut(offset, "not a record (opcode 0x00)")
            if end > size:
                if zero_from < size:  # a record that would run through the zero tail
                    raise _Cut(offset, f"zero-filled from byte {zero_from} to the end: no records there")
                raise _Cut(offset, f"a record of {length} bytes runs past the end of the file")
            if skim and opcode == OPCODE_CHUNK and header_done:
                if zero_from < size and end > zero_from + ZERO_SLACK:
                    raise _Cut(offset, f"zero-filled from byte {zero_from} to the end: no records there")
                handle.seek(end)
                record_offset, offset = offset, end
                yield record_offset, end, None
                continue
            content = memoryview(handle.read(length))
            if len(content) < length:
                raise _Cut(offset, "the file ends inside a record")
            record_offset, offset = offset, end
            if opcode in (OPCODE_CHUNK, OPCODE_MESSAGE) and zero_from < size and end > zero_from + ZERO_SLACK:
                raise _Cut(record_offset, f"zero-filled from byte {zero_from} to the end: no records there")
            if not header_done:
                header_done = True  # the Header record, read when the file was opened
                continue
            if opcode == OPCODE_CHUNK:
                yield record_offset, end, content
            elif opcode == OPCODE_MESSAGE:
                if length < MESSAGE_FIXED.size:
                    raise _Cut(record_offset, "a message record shorter than its header")
                channel_id, _, log_time, _ = MESSAGE_FIXED.unpack_from(content, 0)
                yield [(log_time, channel_id, content[MESSAGE_FIXED.size :])]
            elif opcode in (OPCODE_SCHEMA, OPCODE_CHANNEL):
                yield [parse_definition(opcode, content)]
            elif opcode == OPCODE_MESSAGE_INDEX and skim:
                try:
                    yield _IndexCount(*message_index_count(content))
                except DamageError as err:
                    raise _Cut(record_offset, err.problem) from None
            elif opcode in (OPCODE_FOOTER, OPCODE_DATA_END):  # the summary repeats what the data held
                return

    def _sequential_batches(
        self,
        topics: frozenset[str] | None,
        channels: dict[int, McapChannel],
        schemas: dict[int, Schema],
        counts: dict[int, int],
    ) -> Iterator[list[TimedRaw]]:
        """Every readable message in file order, one list per chunk; damage is reported, never raised."""
        read = 0
        unknown_channel = 0
        last_log_time: int | None = None
        groups = self._record_groups(on_damaged_chunk=self._report_damaged_chunk)
        while True:
            try:
                group = next(groups)
            except StopIteration:
                break
            except _Cut as cut:
                self._damage.lost(
                    truncation_problem(
                        self._damage,
                        self.path.name,
                        f"byte {cut.offset} of {self._size}",
                        cut.reason,
                        read,
                        last_log_time,
                    )
                )
                break
            except READ_ERRORS as err:
                where = f"byte {self._file.tell()} of {self._size}"
                self._damage.lost(
                    truncation_problem(self._damage, self.path.name, where, _reason(err), read, last_log_time)
                )
                break
            batch: list[TimedRaw] = []
            for item in group:
                if isinstance(item, tuple):
                    log_time, channel_id, data = item
                    channel = channels.get(channel_id)
                    if channel is None:
                        unknown_channel += 1
                        continue
                    read += 1
                    counts[channel_id] = counts.get(channel_id, 0) + 1
                    if self._damage.start_ns is None:
                        self._damage.start_ns = log_time
                    last_log_time = log_time if last_log_time is None else max(last_log_time, log_time)
                    if topics is None or channel.topic in topics:
                        batch.append((log_time, channel.topic, data))
                elif isinstance(item, Schema):
                    self._check_redefinition(schemas, item)
                else:
                    self._check_redefinition(channels, item)
            if batch:
                yield batch
        if unknown_channel:
            self._damage.lost(
                f"{self.path.name}: {unknown_channel} messages belong to channels whose description is lost"
            )

    def _check_redefinition(self, known: dict[int, Any], record: Schema | McapChannel) -> None:
        """Adds ``record`` to ``known`` (by id) unless a record of that id is there: a writer may repeat a Schema
        or Channel record, but one that redefines an id would change what its messages are read as. The first
        definition is kept, and a redefinition said."""
        first = known.setdefault(record.id, record)
        if first is record or first == record:
            return
        if isinstance(record, Schema):
            what, old, new = "schema", first.name, record.name
        else:
            what = "channel"
            old, new = (f"{c.topic} ({c.message_encoding}, schema {c.schema_id})" for c in (first, record))
        if old == new:
            old, new = "its first definition", "a different one (metadata or definition text)"
        self._damage.note(
            f"{self.path.name}: {what} id {record.id} is defined twice, as {old} and as {new}: "
            "its messages are read as the first"
        )

    def _report_damaged_chunk(self, offset: int, content: memoryview, reason: str) -> None:
        start, end = struct.unpack_from("<QQ", content, 0) if len(content) >= 16 else (None, None)
        span = (
            f" (log time {seconds(start, self._damage.start_ns):.1f}-{seconds(end, self._damage.start_ns):.1f} s)"
            if start is not None and end is not None
            else ""
        )
        self._damage.lost(
            f"{self.path.name}: chunk at byte {offset}{span} is damaged ({reason}): its messages are lost"
        )

    def close(self) -> None:
        for loader in list(self._loaders):  # readers abandoned unfinished: stop their threads first
            loader.close()
        self._file.close()


def is_mcap(head: bytes) -> bool:
    return head.startswith(MAGIC)
