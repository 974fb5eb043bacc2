"""Builders for the bad-input corpus (tests/test_bad_inputs.py): realistic sessions with one defect each,
damaged copies, and files that are not recordings at all.

A session is planned and rendered once by the simulator (``plan_session`` + ``iter_messages``) and kept
as format-neutral records; ``write_session`` then writes it in any format, after an ``Edit`` has changed,
dropped or added records (NaN joints, a joint missing, bad image sizes, repeated or backward stamps, a
foreign type on the color topic). Files are written with small chunks (unlike the simulator's 4 MiB) so
that truncation and a damaged chunk leave a readable part; MCAP chunks carry CRCs, as ROS 2's recorder
writes them. The oracles (``readable_color_count``, chunk spans) use the mcap and rosbags libraries
directly, not armpipe's readers.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer

from pipeline.simulate import SimConfig
from pipeline.simulate.messages import ImageRecord, JointStateRecord, Record, RosCodec
from pipeline.simulate.session import iter_messages, plan_session, topic_types

FORMATS = ("mcap", "mcap-ros1", "bag", "rosbag2", "rosbag2-mcap")  # the simulator's format names
FILE_SUFFIX = {"mcap": ".mcap", "mcap-ros1": ".mcap", "bag": ".bag", "rosbag2": "", "rosbag2-mcap": ""}
MCAP_CHUNK_BYTES = 128 * 1024
BAG_CHUNK_BYTES = 256 * 1024

JOINT_STATES = "/left_arm/joint_states"
COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
CAMERA_INFO = "/camera/color/camera_info"
STRING_TYPE = "std_msgs/msg/String"

Stamped = tuple[str, int, Record]  # (topic, log_time_ns, record)
Edit = Callable[[str, int, Record, int], Iterable[Stamped]]  # (topic, log ns, record, index on topic) -> out


# -- sessions ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Session:
    """A planned and rendered session: its messages in log-time order, topic types and truth table."""

    config: SimConfig
    topics: tuple[tuple[str, str], ...]
    messages: tuple[Stamped, ...]
    truth: pd.DataFrame

    def count(self, topic: str) -> int:
        return sum(1 for t, _, _ in self.messages if t == topic)


def render_session(config: SimConfig) -> Session:
    plan = plan_session(config, recording="session")
    return Session(config, tuple(topic_types(plan)), tuple(iter_messages(plan)), plan.truth)


@dataclass(frozen=True)
class StringRecord:
    """std_msgs/String: a type that has no business on an image topic."""

    data: str
    msgtype = STRING_TYPE


class CorpusCodec(RosCodec):
    """The simulator's codec plus std_msgs/String."""

    def to_message(self, record: Any) -> Any:
        if isinstance(record, StringRecord):
            return self.typestore.types[STRING_TYPE](data=record.data)
        return super().to_message(record)


# -- writers (small chunks) --------------------------------------------------------------------------------
class _McapWriter:
    def __init__(self, path: Path, ros_version: int) -> None:
        self.codec = CorpusCodec(ros_version)
        self._stream = path.open("wb")
        self._writer = McapFileWriter(
            self._stream, chunk_size=MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD, enable_crcs=True
        )
        self._writer.start(profile="ros2" if ros_version == 2 else "ros1", library="armpipe-bad-corpus")
        self._encoding = "cdr" if ros_version == 2 else "ros1"
        self._schema_encoding = "ros2msg" if ros_version == 2 else "ros1msg"
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        if msgtype not in self._schemas:
            text, _ = self.codec.msgdef(msgtype)
            self._schemas[msgtype] = self._writer.register_schema(
                self.codec.schema_name(msgtype), self._schema_encoding, text.encode()
            )
        self._channels[topic] = self._writer.register_channel(topic, self._encoding, self._schemas[msgtype])

    def write(self, topic: str, log_time_ns: int, record: Any) -> None:
        self._writer.add_message(self._channels[topic], log_time_ns, self.codec.serialize(record), log_time_ns)

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._stream.close()


class _RosbagsWriter:
    """ROS 1 bag (lz4 chunks) or rosbag2 directory, through rosbags' writers."""

    def __init__(self, path: Path, fmt: str) -> None:
        if fmt == "bag":
            self.codec = CorpusCodec(1)
            self._writer: Any = Bag1Writer(path)
            self._writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
            self._writer.chunk_threshold = BAG_CHUNK_BYTES
        else:
            self.codec = CorpusCodec(2)
            storage = StoragePlugin.MCAP if fmt == "rosbag2-mcap" else StoragePlugin.SQLITE3
            self._writer = Bag2Writer(path, version=9, storage_plugin=storage)
        self._writer.open()
        self._connections: dict[str, Any] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.codec.typestore)

    def write(self, topic: str, log_time_ns: int, record: Any) -> None:
        self._writer.write(self._connections[topic], log_time_ns, self.codec.serialize(record))

    def close(self) -> None:
        self._writer.close()


def recording_path(folder: Path, stem: str, fmt: str) -> Path:
    """``folder/<stem>_<fmt>[.suffix]``: unique recording names across formats in one batch."""
    return folder / f"{stem}_{fmt.replace('-', '_')}{FILE_SUFFIX[fmt]}"


def storage_file(recording: Path) -> Path:
    """The one storage file of a recording (the file itself, or a rosbag2 directory's .db3/.mcap)."""
    if recording.is_file():
        return recording
    (found,) = [p for p in recording.iterdir() if p.suffix in (".db3", ".mcap")]
    return found


def write_session(
    session: Session,
    path: Path,
    fmt: str,
    edit: Edit | None = None,
    *,
    retype: dict[str, str] | None = None,
    drop: Iterable[str] = (),
) -> dict[str, int]:
    """Write ``session`` as ``fmt`` at ``path`` after ``edit``; returns the messages written per topic.

    ``retype`` changes a topic's declared type (the edit must then write records of that type);
    ``drop`` leaves topics out entirely (no channel, no messages).
    """
    retype = retype or {}
    dropped = set(drop)
    topics = [(t, retype.get(t, m)) for t, m in session.topics if t not in dropped]
    out = list(_edited(session, edit, dropped))
    _write(path, fmt, topics, out)
    if fmt == "rosbag2-mcap":  # rosbags' MCAP storage has 1 MiB chunks without CRCs: write it as a recorder does
        storage = storage_file(path)
        storage.unlink()
        _write(storage, "mcap", topics, out)
    counts: dict[str, int] = {}
    for topic, _, _ in out:
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def _edited(session: Session, edit: Edit | None, dropped: set[str]) -> Iterable[Stamped]:
    index: dict[str, int] = {}
    for topic, log_ns, record in session.messages:
        if topic in dropped:
            continue
        i = index.get(topic, 0)
        index[topic] = i + 1
        yield from (edit(topic, log_ns, record, i) if edit is not None else [(topic, log_ns, record)])


def _write(path: Path, fmt: str, topics: list[tuple[str, str]], messages: list[Stamped]) -> None:
    writer = _McapWriter(path, 2 if fmt == "mcap" else 1) if fmt.startswith("mcap") else _RosbagsWriter(path, fmt)
    try:
        for topic, msgtype in topics:
            writer.add_topic(topic, msgtype)
        for topic, log_ns, record in messages:
            writer.write(topic, log_ns, record)
    finally:
        writer.close()


# -- edits: one defect each ---------------------------------------------------------------------------------
def _with_stamp(record: Any, stamp_ns: int) -> Any:
    return replace(record, header=replace(record.header, stamp_ns=stamp_ns))


def color_as_string(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
    """Every color message replaced by a std_msgs/String (the topic is declared with that type)."""
    yield topic, log_ns, (StringRecord(f"frame {i}") if topic == COLOR else record)


def short_image_data(every: int) -> Edit:
    """Every ``every``-th color Image loses its last row of data: step * height disagrees with len(data)."""

    def edit(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
        if topic == COLOR and isinstance(record, ImageRecord) and i % every == 0:
            record = replace(record, data=np.asarray(record.data)[: -record.step])
        yield topic, log_ns, record

    return edit


def step_below_row(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
    """Color Images whose step is one byte short of width * 3 (data sized to match the bad step)."""
    if topic == COLOR and isinstance(record, ImageRecord):
        step = record.width * 3 - 1
        record = replace(record, step=step, data=np.asarray(record.data)[: step * record.height])
    yield topic, log_ns, record


def nan_joints(every: int) -> Edit:
    """NaN in joint_2 of every ``every``-th left-arm JointState (every=1: all of them)."""

    def edit(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
        if topic == JOINT_STATES and isinstance(record, JointStateRecord) and i % every == 0:
            position = np.array(record.position, dtype=np.float64)
            position[list(record.name).index("joint_2")] = np.nan
            record = replace(record, position=position)
        yield topic, log_ns, record

    return edit


def without_joint(name: str, every: int = 1) -> Edit:
    """Left-arm JointStates (every ``every``-th) that lack joint ``name`` (its name and its values)."""

    def edit(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
        if topic == JOINT_STATES and isinstance(record, JointStateRecord) and i % every == 0:
            keep = [k for k, joint in enumerate(record.name) if joint != name]
            record = replace(
                record,
                name=tuple(record.name[k] for k in keep),
                position=np.asarray(record.position)[keep],
                velocity=np.asarray(record.velocity)[keep],
                effort=np.zeros(0),
            )
        yield topic, log_ns, record

    return edit


def duplicate_stamps(on: str, every: int) -> Edit:
    """Every ``every``-th message on ``on`` repeats the header stamp of the message before it."""
    previous: dict[str, int] = {}

    def edit(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
        if topic == on:
            stamp = record.header.stamp_ns  # type: ignore[union-attr]
            if i % every == every - 1 and topic in previous:
                record = _with_stamp(record, previous[topic])
            previous[topic] = stamp
        yield topic, log_ns, record

    return edit


def backward_stamps(on: str, every: int, back_ns: int) -> Edit:
    """Every ``every``-th message on ``on`` is stamped ``back_ns`` before the message preceding it."""
    previous: dict[str, int] = {}

    def edit(topic: str, log_ns: int, record: Record, i: int) -> Iterable[Stamped]:
        if topic == on:
            stamp = record.header.stamp_ns  # type: ignore[union-attr]
            if i % every == every - 1 and topic in previous:
                record = _with_stamp(record, previous[topic] - back_ns)
            previous[topic] = stamp
        yield topic, log_ns, record

    return edit


# -- damage ---------------------------------------------------------------------------------------------------
def copy_recording(src: Path, dst: Path) -> Path:
    """A byte copy of a recording (file or rosbag2 directory)."""
    if src.is_file():
        dst.write_bytes(src.read_bytes())
        return dst
    dst.mkdir()
    for item in src.iterdir():
        (dst / item.name).write_bytes(item.read_bytes())
    return dst


def truncate(recording: Path, fraction: float) -> int:
    """Cut the recording's storage file to ``fraction`` of its size; returns the new size."""
    storage = storage_file(recording)
    size = int(storage.stat().st_size * fraction)
    with storage.open("r+b") as handle:
        handle.truncate(size)
    return size


@dataclass(frozen=True)
class ChunkSpan:
    offset: int  # the chunk record's opcode byte
    data_start: int  # its compressed records
    data_end: int
    color_messages: int


def mcap_chunks(path: Path) -> list[ChunkSpan]:
    """Every chunk of an intact MCAP file with the byte range of its compressed data (mcap's StreamReader)."""
    spans = []
    with path.open("rb") as handle:
        reader = StreamReader(handle, emit_chunks=True)
        channels: dict[int, str] = {}
        records = iter(reader.records)
        while True:
            offset = handle.tell()
            record = next(records, None)
            if record is None:
                break
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            if not isinstance(record, Chunk):
                continue
            # opcode, length, start, end, uncompressed size, crc, compression string, records length
            header = 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(record.compression.encode()) + 8
            start = offset + header
            inner = _chunk_color_messages(record, channels)
            spans.append(ChunkSpan(offset, start, start + len(record.data), inner))
    return spans


def _chunk_color_messages(chunk: Chunk, channels: dict[int, str]) -> int:
    from mcap.stream_reader import breakup_chunk

    count = 0
    for item in breakup_chunk(chunk, validate_crc=True):
        if isinstance(item, Channel):
            channels[item.id] = item.topic
        elif isinstance(item, Message) and channels.get(item.channel_id) == COLOR:
            count += 1
    return count


def bag_chunks(path: Path) -> list[ChunkSpan]:
    """Every chunk of an intact ROS 1 bag with its compressed data range and color messages (rosbags' index)."""
    with Bag1Reader(path) as reader:
        color_ids = {c.id for c in reader.connections if c.topic == COLOR}
        per_chunk: dict[int, int] = {}
        for cid in color_ids:
            for entry in reader.indexes[cid]:
                per_chunk[entry.chunk_pos] = per_chunk.get(entry.chunk_pos, 0) + 1
        return sorted(
            (
                ChunkSpan(pos, c.datapos, c.datapos + c.datasize, per_chunk.get(pos, 0))
                for pos, c in reader.chunks.items()
            ),
            key=lambda span: span.offset,
        )


def flip_middle_chunk(recording: Path, fmt: str, n_bytes: int = 16) -> ChunkSpan:
    """XOR ``n_bytes`` in the middle of the compressed data of the recording's middle chunk; returns it."""
    storage = storage_file(recording)
    spans = mcap_chunks(storage) if fmt in ("mcap", "mcap-ros1", "rosbag2-mcap") else bag_chunks(storage)
    span = spans[len(spans) // 2]
    middle = (span.data_start + span.data_end) // 2
    data = bytearray(storage.read_bytes())
    data[middle : middle + n_bytes] = bytes(b ^ 0xA5 for b in data[middle : middle + n_bytes])
    storage.write_bytes(bytes(data))
    return span


def readable_mcap_color_count(path: Path) -> int:
    """Color messages that mcap's StreamReader yields from a (possibly truncated) MCAP before it fails."""
    count = 0
    channels: dict[int, str] = {}
    with path.open("rb") as handle:
        try:
            for record in StreamReader(handle).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and channels.get(record.channel_id) == COLOR:
                    count += 1
        except (McapError, EOFError, struct.error, ValueError):
            pass
    return count


def readable_bag_color_count(spans: list[ChunkSpan], size: int) -> int:
    """Color messages in the chunks of an intact bag that end before byte ``size``."""
    return sum(span.color_messages for span in spans if span.data_end <= size)


def readable_sqlite_color_count(db3: Path, scratch: Path) -> int:
    """Color rows of a truncated rosbag2 .db3 that a plain table scan reads whole (stdlib sqlite3).

    The file is copied to ``scratch`` and padded with zeros to the page count its header declares (the
    missing pages read as empty); the messages table is then scanned in rowid order, which is the order
    rosbag2 inserted them (log time), up to the first page that is gone.
    """
    import shutil
    import sqlite3

    copy = scratch / db3.name
    shutil.copyfile(db3, copy)
    with copy.open("r+b") as handle:
        header = handle.read(100)
        (page_size,) = struct.unpack(">H", header[16:18])
        (page_count,) = struct.unpack(">I", header[28:32])
        handle.truncate(max(handle.seek(0, 2), (65536 if page_size == 1 else page_size) * page_count))
    connection = sqlite3.connect(f"file:{copy}?immutable=1", uri=True)
    count = 0
    try:
        (color_id,) = connection.execute("SELECT id FROM topics WHERE name = ?", (COLOR,)).fetchone()
        for topic_id, data in connection.execute("SELECT topic_id, data FROM messages"):
            count += int(topic_id == color_id and isinstance(data, bytes))
    except sqlite3.DatabaseError:
        pass
    finally:
        connection.close()
        copy.unlink()
    return count


# -- not recordings ------------------------------------------------------------------------------------------
def random_bytes(n: int, seed: int, prefix: bytes = b"") -> bytes:
    return prefix + np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def hash_tree(root: Path) -> dict[str, str]:
    """Every file below ``root`` (or ``root`` itself) -> its bytes' BLAKE2 digest (hex)."""
    import hashlib

    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return {os.fspath(p): hashlib.blake2b(p.read_bytes()).hexdigest() for p in files}
