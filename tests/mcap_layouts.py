"""Every MCAP layout that the spec allows, written from one real message stream.

The MCAP conformance suite (foxglove/mcap, tests/conformance/variants) writes each of its inputs once per
combination of ten features; its names are kept here:

    ch   chunks            messages (with their Schema and Channel records) inside Chunk records
    mx   message index     Message Index records after each chunk
    st   statistics        a Statistics record in the summary
    rsh  repeated schemas  the Schema records repeated in the summary
    rch  repeated channels the Channel records repeated in the summary
    ax   attachment index  Attachment Index records in the summary
    mdx  metadata index    Metadata Index records in the summary
    chx  chunk index       Chunk Index records in the summary
    sum  summary offsets   Summary Offset records, one per summary group
    pad  padding           extra bytes at the end of every record whose format allows it (the spec: "records
                           may be extended by adding new fields at the end"; readers must skip them)

with the suite's rules: mx and chx need ch, sum needs at least one summary group. Chunked layouts are
written once per chunk compression (none, lz4, zstd): 508 x 3 + 126 unchunked = 1650 layouts.

The records are written here byte by byte (``mcap.records``' serialisers, then padding and offsets by hand),
because mcap's Writer always repeats channels and schemas it knows and cannot pad. Schema and Channel
records are written where a recorder writes them: just before the first message on the channel (in that
message's chunk), zero-message channels at the start. One attachment and one metadata record, which a ROS 2
stream rarely has, are added between chunks so that ax and mdx describe something.
"""

from __future__ import annotations

import itertools
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

MAGIC = b"\x89MCAP0\r\n"
FEATURES = ("ch", "mx", "st", "rsh", "rch", "ax", "mdx", "chx", "sum", "pad")
SUMMARY_GROUPS = ("chx", "rsh", "rch", "mdx", "ax", "st")  # features that put records in the summary
COMPRESSIONS = ("", "lz4", "zstd")
PAD = b"\x01\xff\xff"  # what the conformance suite appends
# Records whose layout ends in a field of its own length, so they cannot be extended (the spec).
UNPADDABLE = {Opcode.MESSAGE, Opcode.CHUNK, Opcode.DATA_END, Opcode.FOOTER}


@dataclass(frozen=True)
class Layout:
    """One combination of features and a chunk compression ('' for none, or for unchunked files)."""

    features: frozenset[str]
    compression: str = ""

    @property
    def name(self) -> str:
        parts = sorted(self.features) or ["plain"]
        return "-".join(parts) + (f"-{self.compression}" if self.compression else "")

    def has(self, feature: str) -> bool:
        return feature in self.features


def layouts() -> list[Layout]:
    """Every valid layout (1650), in a fixed order."""
    out = []
    for bits in itertools.product((False, True), repeat=len(FEATURES)):
        features = frozenset(name for name, on in zip(FEATURES, bits, strict=True) if on)
        if ("mx" in features or "chx" in features) and "ch" not in features:
            continue
        if "sum" in features and not features & set(SUMMARY_GROUPS):
            continue
        for compression in COMPRESSIONS if "ch" in features else ("",):
            out.append(Layout(features, compression))
    return out


@dataclass
class Stream:
    """What a recording holds, independent of its layout: records in the order a recorder wrote them."""

    profile: str
    library: str
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    attachment: Attachment | None = None
    metadata: Metadata | None = None

    def topic(self, message: Message) -> str:
        return self.channels[message.channel_id].topic


def read_stream(path: Path) -> Stream:
    """Every Schema, Channel and Message record of an MCAP file (chunks opened), plus one attachment and
    one metadata record."""
    with path.open("rb") as handle:
        records = list(StreamReader(handle).records)
    header = next(r for r in records if isinstance(r, Header))
    stream = Stream(header.profile, header.library)
    for record in records:
        if isinstance(record, Schema):
            stream.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            stream.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            stream.messages.append(record)
        elif isinstance(record, Attachment) and stream.attachment is None:
            stream.attachment = record
        elif isinstance(record, Metadata) and stream.metadata is None:
            stream.metadata = record
    first = min((m.log_time for m in stream.messages), default=0)
    if stream.attachment is None:
        stream.attachment = Attachment(first, first, "calibration.yaml", "application/yaml", b"camera: {fx: 600}\n")
    if stream.metadata is None:
        stream.metadata = Metadata("armpipe_layout_test", {"lab": "test", "arm": "left"})
    return stream


def _serialized(record: McapRecord, pad: bool) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    data = builder.end()
    if pad and data[0] not in UNPADDABLE:
        length = struct.unpack_from("<Q", data, 1)[0] + len(PAD)
        data = data[:1] + struct.pack("<Q", length) + data[9:] + PAD
    return data


def _compress(compression: str, data: bytes) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdCompressor().compress(data)
    if compression == "lz4":
        return lz4.frame.compress(data)
    return data


class _File:
    """The bytes of one file being written, with the bookkeeping for its summary."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.pad = layout.has("pad")
        self.out = bytearray(MAGIC)
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.chunk: bytearray = bytearray()
        self.chunk_times: list[int] = []
        self.chunk_offsets: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset in chunk)

    def write(self, record: McapRecord) -> int:
        """Appends a top-level record; returns its offset."""
        offset = len(self.out)
        self.out += _serialized(record, self.pad)
        return offset

    def add(self, record: Schema | Channel | Message) -> None:
        """A data record: into the open chunk when chunking, else at the top level."""
        if not self.layout.has("ch"):
            self.write(record)
            return
        if isinstance(record, Message):
            self.chunk_offsets.setdefault(record.channel_id, []).append((record.log_time, len(self.chunk)))
            self.chunk_times.append(record.log_time)
        self.chunk += _serialized(record, self.pad)

    def flush_chunk(self) -> None:
        if not self.chunk:
            return
        raw = bytes(self.chunk)
        data = _compress(self.layout.compression, raw)
        start, end = (min(self.chunk_times), max(self.chunk_times)) if self.chunk_times else (0, 0)
        chunk_record = struct.pack("<QQQI", start, end, len(raw), zlib.crc32(raw))
        chunk_record += struct.pack("<I", len(self.layout.compression)) + self.layout.compression.encode()
        chunk_record += struct.pack("<Q", len(data)) + data
        chunk_start = len(self.out)
        self.out += struct.pack("<BQ", Opcode.CHUNK, len(chunk_record)) + chunk_record
        chunk_length = len(self.out) - chunk_start
        index_offsets: dict[int, int] = {}
        if self.layout.has("mx"):
            for channel_id in sorted(self.chunk_offsets):
                index_offsets[channel_id] = self.write(MessageIndex(channel_id, self.chunk_offsets[channel_id]))
        self.chunk_indexes.append(
            ChunkIndex(
                chunk_length=chunk_length,
                chunk_start_offset=chunk_start,
                compression=self.layout.compression,
                compressed_size=len(data),
                message_end_time=end,
                message_index_length=len(self.out) - chunk_start - chunk_length,
                message_index_offsets=index_offsets,
                message_start_time=start,
                uncompressed_size=len(raw),
            )
        )
        self.chunk = bytearray()
        self.chunk_times = []
        self.chunk_offsets = {}


def write_layout(stream: Stream, layout: Layout, path: Path, chunk_bytes: int = 1024) -> Path:
    """``stream`` as an MCAP file of ``layout`` at ``path``; chunks close after ``chunk_bytes`` of records."""
    f = _File(layout)
    f.write(Header(stream.profile, stream.library))
    used = {m.channel_id for m in stream.messages}
    written_schemas: set[int] = set()
    written_channels: set[int] = set()

    def declare(channel_id: int) -> None:
        channel = stream.channels[channel_id]
        if channel.schema_id and channel.schema_id not in written_schemas:
            written_schemas.add(channel.schema_id)
            f.add(stream.schemas[channel.schema_id])
        written_channels.add(channel_id)
        f.add(channel)

    for channel_id in stream.channels:
        if channel_id not in used:
            declare(channel_id)
    middle = len(stream.messages) // 2
    counts: dict[int, int] = {}
    for i, message in enumerate(stream.messages):
        if i == middle:  # attachments and metadata sit between chunks, never inside one
            f.flush_chunk()
            assert stream.attachment is not None and stream.metadata is not None
            attachment_offset = f.write(stream.attachment)
            attachment_length = len(f.out) - attachment_offset
            metadata_offset = f.write(stream.metadata)
            metadata_length = len(f.out) - metadata_offset
            if layout.has("ax"):
                a = stream.attachment
                index = AttachmentIndex(
                    attachment_offset, attachment_length, a.log_time, a.create_time, len(a.data), a.name, a.media_type
                )
                f.attachment_indexes.append(index)
            if layout.has("mdx"):
                f.metadata_indexes.append(MetadataIndex(metadata_offset, metadata_length, stream.metadata.name))
        if message.channel_id not in written_channels:
            declare(message.channel_id)
        f.add(message)
        counts[message.channel_id] = counts.get(message.channel_id, 0) + 1
        if len(f.chunk) >= chunk_bytes:
            f.flush_chunk()
    f.flush_chunk()
    f.write(DataEnd(zlib.crc32(f.out)))

    summary_start = len(f.out)
    groups: list[tuple[int, int, int]] = []  # (opcode, start, length)

    def group(opcode: int, records: list[McapRecord]) -> None:
        start = len(f.out)
        for record in records:
            f.write(record)
        if len(f.out) > start:
            groups.append((opcode, start, len(f.out) - start))

    if layout.has("rsh"):
        group(Opcode.SCHEMA, [stream.schemas[i] for i in sorted(written_schemas)])
    if layout.has("rch"):
        group(Opcode.CHANNEL, [stream.channels[i] for i in sorted(written_channels)])
    if layout.has("st"):
        times = [m.log_time for m in stream.messages]
        statistics = Statistics(
            attachment_count=1,
            channel_count=len(written_channels),
            channel_message_counts=counts,
            chunk_count=len(f.chunk_indexes),
            message_count=len(stream.messages),
            message_end_time=max(times, default=0),
            message_start_time=min(times, default=0),
            metadata_count=1,
            schema_count=len(written_schemas),
        )
        group(Opcode.STATISTICS, [statistics])
    group(Opcode.METADATA_INDEX, list(f.metadata_indexes))
    group(Opcode.ATTACHMENT_INDEX, list(f.attachment_indexes))
    if layout.has("chx"):
        group(Opcode.CHUNK_INDEX, list(f.chunk_indexes))
    has_summary = len(f.out) > summary_start
    summary_offset_start = 0
    if layout.has("sum") and groups:
        summary_offset_start = len(f.out)
        for opcode, start, length in groups:
            f.write(SummaryOffset(opcode, start, length))
    footer_start = len(f.out)
    summary_start = summary_start if has_summary else 0
    crc_input = bytes(f.out[summary_start or footer_start :]) + struct.pack(
        "<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start
    )
    f.write(Footer(summary_start, summary_offset_start, zlib.crc32(crc_input) if has_summary else 0))
    f.out += MAGIC
    path.write_bytes(bytes(f.out))
    return path


def write_layouts(stream: Stream, folder: Path, chosen: list[Layout] | None = None, **kwargs: int) -> Iterator[Path]:
    """Each layout (all by default) of ``stream`` as ``folder/<name>.mcap``."""
    folder.mkdir(parents=True, exist_ok=True)
    for layout in chosen if chosen is not None else layouts():
        yield write_layout(stream, layout, folder / f"{layout.name}.mcap", **kwargs)
