"""What every recording reader offers, and the one implementation they share.

A recording is one or more storage files (``Source``: an MCAP file, a ROS 1 bag, a rosbag2 sqlite3 file).
``Recording`` merges its sources' raw streams by log time, decodes on request through
``MessageTypes`` and keeps the problems the sources report (damage, lost chunks) in ``problems``.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Callable, Collection, Hashable, Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from types import TracebackType
from typing import Protocol, runtime_checkable

from pipeline.errors import DecodeError, RecordingError
from pipeline.readers._typestores import Definition, MessageTypes
from pipeline.records import Message, TopicInfo

RawMessage = tuple[str, int, bytes | memoryview]  # (topic, log_time_ns, serialized bytes)
# Sources yield log time first so that heapq.merge can order several of them.
TimedRaw = tuple[int, str, bytes | memoryview]

NS_PER_S = 1_000_000_000
METADATA = "metadata.yaml"  # a rosbag2 directory's index
ZERO_SCAN_BLOCK = 1 << 20  # bytes read per step of the backwards pass over a zero tail
# A record may end in a few zero bytes of its own (an lz4 frame's end mark is four), so the zero tail can
# start a little before the last record written ends. A record that reaches further into the zeros than
# this was cut by them: its last bytes were never written.
ZERO_SLACK = 16
# A chunk claiming (or decompressing to) more than this is refused as damage rather than decompressed: writers
# make chunks of a few MB (mcap's default 1 MB, ROS 2's recorder 768 kB-4 MB, rosbag 768 kB), while a hostile
# file can claim any size (zeros compress about 30000:1 with zstd).
MAX_CHUNK_BYTES = 2 << 30
# The latest log time a recording can hold: ROS times are signed 64-bit nanoseconds (MCAP's field is unsigned, so a
# damaged or hostile file can hold more; numpy's int64 arrays of stamps cannot).
MAX_LOG_TIME_NS = (1 << 63) - 1


def decompress_lz4(data: bytes | memoryview, limit: int) -> bytes:
    """An lz4 frame decompressed, never more than one byte past ``limit`` (the caller checks the length).

    A frame that declares its size within the limit (roslz4's and mcap's do) is decompressed in one call into
    a buffer of that size: lz4 itself fails a frame holding more than it declares. Any other is decompressed
    in steps up to the limit, about 10 % slower (python-lz4's ``decompress`` has no bound)."""
    import lz4.frame

    declared = lz4.frame.get_frame_info(data)["content_size"]
    if 0 < declared <= limit:
        return lz4.frame.decompress(data)
    return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1)


_ZEROS = bytes(ZERO_SCAN_BLOCK)


@runtime_checkable
class RecordingReader(Protocol):
    """One open recording, whatever its format. Use as a context manager."""

    path: Path
    format: str  # 'mcap-ros2' | 'mcap-ros1' | 'ros1-bag' | 'rosbag2-sqlite3' | 'rosbag2-mcap'
    problems: list[str]
    truncated: bool

    @property
    def skipped_messages(self) -> dict[str, int]: ...  # topic -> messages skipped as unusable so far

    def topics(self) -> dict[str, TopicInfo]: ...

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Message]: ...

    def raw_messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]: ...

    def close(self) -> None: ...

    def __enter__(self) -> RecordingReader: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...


@dataclass(frozen=True)
class Channel:
    """One topic as one storage file describes it."""

    topic: str
    msgtype: str  # normalised ROS 2 form
    serialization: str  # "cdr" or "ros1"
    count: int
    definition: Definition | None = None


@dataclass
class Damage:
    """Problems found while reading, shared by a recording and its sources."""

    problems: list[str] = field(default_factory=list)
    data_lost: bool = False
    start_ns: int | None = None  # the recording's first log time, when known: damage is reported relative to it
    expected_s: float | None = None  # the recording's length as its metadata declares it, when it does
    lost_problems: list[str] = field(default_factory=list)  # the problems of ``lost``, in order
    skipped: dict[str, int] = field(default_factory=dict)  # topic -> messages skipped as unusable
    _skipped: dict[tuple[str, str], set[Hashable]] = field(default_factory=dict, repr=False)
    _skip_lines: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    _skip_first: dict[tuple[str, str], str] = field(default_factory=dict, repr=False)

    def note(self, problem: str) -> None:
        """A problem that loses no data (an approximate order, a metadata mismatch)."""
        if problem not in self.problems:
            self.problems.append(problem)

    def lost(self, problem: str) -> None:
        """Part of the recording cannot be read."""
        self.data_lost = True
        if problem not in self.lost_problems:
            self.lost_problems.append(problem)
        self.note(problem)

    def skip(self, topic: str, message: Hashable, what: str, first: str) -> None:
        """One message on ``topic`` cannot be used (``what``: "cannot be decoded as ..."; ``first``: why,
        for the first one) and is skipped. Counted per topic and kind in one problem line that is kept up
        to date; ``message`` identifies the message, so that reading a recording twice counts it once."""
        key = (topic, what)
        seen = self._skipped.setdefault(key, set())
        if message in seen:
            return
        seen.add(message)
        self.data_lost = True
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        first = self._skip_first.setdefault(key, first)  # the line keeps naming the first one
        line = f"topic {topic}: {len(seen)} messages {what} and were skipped (first {first})"
        index = self._skip_lines.get(key)
        if index is None:
            self._skip_lines[key] = len(self.problems)
            self.problems.append(line)
        else:
            self.problems[index] = line


class Source(Protocol):
    """One storage file of a recording."""

    path: Path

    def channels(self) -> list[Channel]: ...

    def raw(self, topics: frozenset[str] | None) -> Iterator[TimedRaw]: ...

    def close(self) -> None: ...


def seconds(log_time_ns: int, start_ns: int | None) -> float:
    """Log time in seconds since ``start_ns`` (the recording's first message)."""
    return (log_time_ns - (start_ns if start_ns is not None else log_time_ns)) / NS_PER_S


def truncation_problem(
    damage: Damage, name: str, where: str, reason: str, read: int, last_log_time_ns: int | None
) -> str:
    """One line for data lost from ``where`` on: what was read before it and up to when."""
    if read and last_log_time_ns is not None:
        got = f"read {read} messages up to log time {seconds(last_log_time_ns, damage.start_ns):.1f} s"
        if damage.expected_s:
            got += f" of the ~{damage.expected_s:.1f} s declared"
    else:
        got = "no message before it is readable"
    return f"{name}: truncated or damaged at {where} ({reason}): {got}; the rest is lost"


def zero_tail_start(fd: int, size: int) -> int:
    """Where the run of zero bytes that ends the file starts (``size`` when the last byte is not zero).

    One backwards pass in growing blocks, each compared with a block of zeros (a memcmp) and only the
    last, partly zero one stripped, so a gigabyte of zeros costs one read of it (16 MB: ~30 ms when
    cached), not millions of parsed records.
    """
    end = size
    block = 4096
    while end > 0:
        start = max(0, end - block)
        data = os.pread(fd, end - start, start)
        if data != _ZEROS[: len(data)]:
            return start + len(data.rstrip(b"\0"))
        end = start
        block = min(block * 4, ZERO_SCAN_BLOCK)
    return 0


def ordered_by_log_time(batches: Iterable[list[TimedRaw]], on_disorder: Callable[[], None]) -> Iterator[TimedRaw]:
    """Log-time order for a sequential (index-less) scan, chunk by chunk.

    Each batch (the messages of one chunk) is sorted; a message is held back until no later batch can
    still hold an earlier one, assuming batches start in non-decreasing time (true for any recorder that
    writes messages as they arrive). Memory stays about one chunk. Calls ``on_disorder`` once if a batch
    starts before a message already yielded (the order is then only approximate).
    """
    heap: list[tuple[int, int, str, bytes | memoryview]] = []
    sequence = 0
    last_yielded: int | None = None
    disorder_reported = False
    for batch in batches:
        if not batch:
            continue
        batch_start = min(item[0] for item in batch)
        while heap and heap[0][0] < batch_start:
            log_time, _, topic, data = heapq.heappop(heap)
            last_yielded = log_time
            yield log_time, topic, data
        if last_yielded is not None and batch_start < last_yielded and not disorder_reported:
            disorder_reported = True
            on_disorder()
        for log_time, topic, data in batch:
            heapq.heappush(heap, (log_time, sequence, topic, data))
            sequence += 1
    while heap:
        log_time, _, topic, data = heapq.heappop(heap)
        yield log_time, topic, data


class Recording:
    """A recording made of one or more sources; implements ``RecordingReader``."""

    def __init__(
        self,
        path: Path,
        fmt: str,
        sources: list[Source],
        damage: Damage,
        *,
        declared: dict[str, tuple[str, int]] | None = None,
    ) -> None:
        """``declared``: topic -> (msgtype, count) from a rosbag2 metadata.yaml (zero-count topics too)."""
        self.path = path
        self.format = fmt
        self._sources = sources
        self._damage = damage
        self._declared = declared
        self._topics: dict[str, TopicInfo] | None = None
        self._types: MessageTypes | None = None

    # -- state shared with the sources -------------------------------------------------------------
    @property
    def problems(self) -> list[str]:
        return self._damage.problems

    @property
    def truncated(self) -> bool:
        return self._damage.data_lost

    @property
    def skipped_messages(self) -> dict[str, int]:
        """Per topic, the messages skipped so far because their bytes are unusable (they do not decode,
        or their per-message compression does not undo). Each topic's count is also one line in
        ``problems``, kept up to date while reading."""
        return dict(self._damage.skipped)

    # -- topics and types ---------------------------------------------------------------------------
    def _channels(self) -> list[Channel]:
        return [channel for source in self._sources for channel in source.channels()]

    def topics(self) -> dict[str, TopicInfo]:
        """Every topic with its type and message count (a rosbag2's zero-count topics too). RecordingError
        when damage left no message readable at all (say, cut inside its first chunk): a recording whose
        topics are all missing or empty for that reason is a damaged file, not a recording without them."""
        topics = self._topic_infos()
        if self._damage.data_lost and not any(info.count for info in topics.values()):
            lost = self._damage.lost_problems
            raise RecordingError(f"no message is readable: {lost[0] if lost else 'damaged'}", path=self.path)
        return topics

    def _topic_infos(self) -> dict[str, TopicInfo]:
        if self._topics is not None:
            return self._topics
        msgtypes: dict[str, str] = {}
        serializations: dict[str, str] = {}
        counts: dict[str, int] = {}
        for channel in self._channels():
            if channel.topic in msgtypes and msgtypes[channel.topic] != channel.msgtype:
                self._damage.note(
                    f"topic {channel.topic} has several types ({msgtypes[channel.topic]}, {channel.msgtype}); "
                    f"treating it as {msgtypes[channel.topic]}"
                )
            msgtypes.setdefault(channel.topic, channel.msgtype)
            serializations.setdefault(channel.topic, channel.serialization)
            counts[channel.topic] = counts.get(channel.topic, 0) + channel.count
        default_serialization = next(iter(serializations.values()), "cdr")
        differing = []
        for topic, (msgtype, declared_count) in (self._declared or {}).items():
            msgtypes.setdefault(topic, msgtype)
            serializations.setdefault(topic, default_serialization)
            stored = counts.setdefault(topic, 0)
            if stored != declared_count:
                differing.append(f"{topic} {declared_count} -> {stored}")
        if differing:
            self._damage.note(
                f"message counts differ between metadata.yaml and the readable storage: {', '.join(differing)}"
            )
        self._topics = {
            topic: TopicInfo(topic, msgtypes[topic], counts[topic], serializations[topic]) for topic in sorted(msgtypes)
        }
        return self._topics

    def _message_types(self) -> MessageTypes:
        if self._types is None:
            channels = self._channels()
            serialization = channels[0].serialization if channels else "cdr"
            definitions = [channel.definition for channel in channels if channel.definition is not None]
            self._types = MessageTypes(serialization, definitions)
            for problem in self._types.problems:
                self._damage.note(problem)
        return self._types

    def has_header(self, topic: str) -> bool:
        """Whether the messages on ``topic`` start with a std_msgs/Header (so carry a header stamp)."""
        info = self.topics().get(topic)
        return info is not None and self._message_types().has_header(info.msgtype)

    def decoder(self, topic: str) -> Callable[[bytes | memoryview], object]:
        """The decode function for ``topic``; DecodeError when its type cannot be decoded."""
        info = self.topics().get(topic)
        if info is None:
            raise DecodeError("no such topic in the recording", path=self.path, topic=topic)
        decode = self._message_types().decoder(info.msgtype)
        if decode is None:
            raise DecodeError(
                f"cannot decode {info.msgtype}: the recording has no definition for it and it is not a "
                "standard ROS message type",
                path=self.path,
                topic=topic,
            )
        return decode

    # -- reading -------------------------------------------------------------------------------------
    def _wanted(self, topics: Collection[str] | None) -> frozenset[str] | None:
        return None if topics is None else frozenset(topics)

    def _timed(self, topics: Collection[str] | None) -> Iterator[TimedRaw]:
        wanted = self._wanted(topics)
        streams = [source.raw(wanted) for source in self._sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=itemgetter(0))
        return self._within_time_range(merged)

    def _within_time_range(self, stream: Iterator[TimedRaw]) -> Iterator[TimedRaw]:
        """``stream`` less the messages whose log time no ROS time can hold (MCAP stores u64 nanoseconds, ROS
        times are int64): each is skipped and counted per topic, so the rest of the recording is read."""
        for log_time, topic, data in stream:
            if log_time > MAX_LOG_TIME_NS:
                self._damage.skip(
                    topic, (log_time, len(data)), "have a log time at or past 2^63 ns (no ROS time)", f"{log_time} ns"
                )
                continue
            yield log_time, topic, data

    def raw_messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        for log_time, topic, data in self._timed(topics):
            yield topic, log_time, data

    def messages(self, topics: Collection[str] | None = None) -> Iterator[Message]:
        """Decoded messages in log-time order. A message whose bytes do not decode is skipped and counted
        (``skipped_messages``, one line per topic in ``problems``); a requested topic whose type cannot be
        decoded at all raises DecodeError."""
        known = self.topics()
        if topics is None:
            # Everything that can be decoded; what cannot is named in problems instead of raising.
            names = [topic for topic in known if self._message_types().decoder(known[topic].msgtype)]
            for topic in sorted(set(known) - set(names)):
                self._damage.note(f"topic {topic}: skipped, cannot decode {known[topic].msgtype}")
        else:
            names = [topic for topic in topics if topic in known]
        decoders = {topic: self.decoder(topic) for topic in names}
        msgtypes = {topic: known[topic].msgtype for topic in names}
        for log_time, topic, data in self._timed(names):
            try:
                decoded = decoders[topic](data)
            except Exception as err:  # rosbags raises SerdeError, struct.error, ... on bad bytes
                reason = str(err).splitlines()[0] if str(err) else type(err).__name__
                self._damage.skip(
                    topic,
                    (log_time, len(data)),
                    f"cannot be decoded as {msgtypes[topic]}",
                    f"at log time {seconds(log_time, self._damage.start_ns):.3f} s: {reason}",
                )
                continue
            yield Message(topic, msgtypes[topic], log_time, decoded)

    # -- lifetime ------------------------------------------------------------------------------------
    def close(self) -> None:
        for source in self._sources:
            source.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.format} {self.path}>"
