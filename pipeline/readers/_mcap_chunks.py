"""Loading MCAP chunks off the reading thread, without copying their messages.

``mcap``'s ``breakup_chunk`` decompresses a chunk, checks its CRC with ``zlib`` and copies every message's
payload out of the decompressed buffer into its own ``bytes``. For a recording of raw images that is
three passes over gigabytes on one thread, most of it while holding the GIL. Here a chunk record is read
with ``os.pread`` (no shared file position, so any thread may read), decompressed (``zstandard`` and ``lz4``
release the GIL), checked with ISA-L's CRC32 (several times zlib's speed, also without the GIL) and split
into messages that are ``memoryview`` slices of the decompressed buffer; ``chunk_loader`` runs that on
worker threads a few chunks ahead of the consumer (see ``_prefetch``).

The record layouts are the MCAP specification's (https://mcap.dev/spec): a chunk is
``start u64, end u64, uncompressed_size u64, uncompressed_crc u32, compression str, records bytes`` and
inside it only Schema, Channel and Message records appear; messages are
``channel_id u16, sequence u32, log_time u64, publish_time u64, data``.
"""

from __future__ import annotations

import os
import struct
import threading
from collections.abc import Sequence
from io import BytesIO
from operator import itemgetter
from typing import cast

import zstandard
from isal import isal_zlib
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.records import Channel, ChunkIndex, Schema

from pipeline.errors import DamageError
from pipeline.readers._base import MAX_CHUNK_BYTES, decompress_lz4
from pipeline.readers._prefetch import Prefetcher

OPCODE_SCHEMA = 0x03
OPCODE_CHANNEL = 0x04
OPCODE_MESSAGE = 0x05
OPCODE_CHUNK = 0x06
OPCODE_MESSAGE_INDEX = 0x07
RECORD_PREFIX = struct.Struct("<BQ")  # opcode, content length
CHUNK_FIXED = struct.Struct("<QQQI")  # message start, message end, uncompressed size, uncompressed crc
MESSAGE_FIXED = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
MESSAGE_INDEX_FIXED = struct.Struct("<HI")  # channel id, byte length of the (log time u64, offset u64) pairs
MESSAGE_INDEX_ENTRY_BYTES = 16

# (log_time_ns, channel_id, payload) for one message of a chunk
ChunkMessage = tuple[int, int, memoryview]


class ChunkMessages(list[ChunkMessage]):
    """A chunk's messages (a list), with the Channel records the chunk holds in ``channels``: a reader reading
    through the summary checks them against it (a channel id defined twice, differently)."""

    channels: list[Channel]


_local = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's zstd decompressor: a context is not thread-safe, and making one per chunk costs about a
    fifth of the decompression's CPU (measured on 200 chunks of 640x480 images: 2.2 s fresh, 1.75 s reused)."""
    dctx = getattr(_local, "zstd", None)
    if dctx is None:
        dctx = _local.zstd = zstandard.ZstdDecompressor()
    return dctx


def _decompress(compression: str, data: memoryview, size: int) -> bytes | memoryview:
    """The chunk's records, never more than ``size`` bytes of output (the chunk record's own figure, at most
    MAX_CHUNK_BYTES): python-zstandard allocates what a zstd frame header declares whatever its
    ``max_output_size``, so a frame declaring more than the record is refused before any allocation, and lz4
    stops one byte past ``size``."""
    if compression and size > MAX_CHUNK_BYTES:
        raise DamageError(
            f"chunk claims {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES >> 20} MiB read at once"
        )
    if compression == "zstd":
        try:
            declared = zstandard.frame_content_size(data)  # -1: not in the frame header
            if declared > size:
                raise DamageError(f"chunk's zstd frame declares {declared} bytes, its record {size}")
            return _zstd().decompress(data, max_output_size=size)
        except zstandard.ZstdError as err:
            raise DamageError(f"zstd: {err}") from None
    if compression == "lz4":
        try:
            return decompress_lz4(data, size)
        except RuntimeError as err:  # python-lz4's one error type for a bad frame
            raise DamageError(f"lz4: {err}") from None
    if compression == "":
        return data
    raise DamageError(f"unsupported chunk compression {compression!r}")


def load_chunk(fd: int, chunk_index: ChunkIndex, channel_ids: frozenset[int]) -> ChunkMessages:
    """The messages on ``channel_ids`` of one chunk, sorted by log time; raises DamageError for a damaged
    chunk (OSError when the file cannot be read)."""
    record = memoryview(os.pread(fd, chunk_index.chunk_length, chunk_index.chunk_start_offset))
    if len(record) < chunk_index.chunk_length:
        raise DamageError("chunk record runs past the end of the file")
    opcode, length = RECORD_PREFIX.unpack_from(record, 0)
    if opcode != OPCODE_CHUNK:
        raise DamageError(f"the chunk index points at a record of opcode {opcode:#04x}, not a chunk")
    end = RECORD_PREFIX.size + length
    if end > len(record):
        raise DamageError("chunk record length exceeds its index entry")
    return _messages(memoryview(chunk_data(record[RECORD_PREFIX.size : end])), channel_ids)


def chunk_data(content: memoryview) -> bytes | memoryview:
    """The decompressed, CRC-checked records of a chunk record's content (what follows opcode and length)."""
    if len(content) < CHUNK_FIXED.size + U32.size:
        raise DamageError("chunk record shorter than its fixed fields")
    _, _, uncompressed_size, crc = CHUNK_FIXED.unpack_from(content, 0)
    pos = CHUNK_FIXED.size
    (name_len,) = U32.unpack_from(content, pos)
    pos += U32.size
    if pos + name_len + U64.size > len(content):
        raise DamageError("chunk compression name runs past the chunk record")
    try:
        compression = bytes(content[pos : pos + name_len]).decode("utf-8")
    except UnicodeDecodeError:
        raise DamageError("chunk compression name is not UTF-8") from None
    pos += name_len
    (records_len,) = U64.unpack_from(content, pos)
    pos += U64.size
    if pos + records_len > len(content):
        raise DamageError("chunk records length exceeds the chunk record")
    data = _decompress(compression, content[pos : pos + records_len], uncompressed_size)
    if len(data) != uncompressed_size:
        raise DamageError(f"chunk decompressed to {len(data)} bytes, expected {uncompressed_size}")
    if crc != 0:
        actual = isal_zlib.crc32(data)
        if actual != crc:
            raise DamageError(f"chunk CRC mismatch: expected {crc}, computed {actual}")
    return data


def chunk_records(data: memoryview) -> list[Schema | Channel | ChunkMessage]:
    """Every Schema, Channel and Message record of decompressed chunk records, in order; messages as
    ``(log_time, channel_id, payload view)``. Records are bounded by their own length, so fields added at
    their end (the spec allows it; the conformance suite's padding) are skipped: mcap's ``breakup_chunk``
    reads Schema and Channel records field by field and loses its place on such bytes."""
    out: list[Schema | Channel | ChunkMessage] = []
    pos, size = 0, len(data)
    while pos < size:
        if pos + RECORD_PREFIX.size > size:
            raise DamageError("record header inside the chunk runs past its end")
        opcode, length = RECORD_PREFIX.unpack_from(data, pos)
        pos += RECORD_PREFIX.size
        if pos + length > size:
            raise DamageError("record inside the chunk runs past its end")
        if opcode == OPCODE_MESSAGE:
            if length < MESSAGE_FIXED.size:
                raise DamageError("message record inside the chunk is shorter than its header")
            channel_id, _, log_time, _ = MESSAGE_FIXED.unpack_from(data, pos)
            out.append((log_time, channel_id, data[pos + MESSAGE_FIXED.size : pos + length]))
        elif opcode in (OPCODE_SCHEMA, OPCODE_CHANNEL):
            out.append(parse_definition(opcode, data[pos : pos + length]))
        pos += length
    return out


def message_index_count(content: memoryview) -> tuple[int, int]:
    """(channel id, messages it indexes) of a Message Index record's content; DamageError when it is cut."""
    if len(content) < MESSAGE_INDEX_FIXED.size:
        raise DamageError("message index record shorter than its header")
    channel_id, length = MESSAGE_INDEX_FIXED.unpack_from(content, 0)
    if MESSAGE_INDEX_FIXED.size + length > len(content) or length % MESSAGE_INDEX_ENTRY_BYTES:
        raise DamageError("message index record's entries do not fit it")
    return channel_id, length // MESSAGE_INDEX_ENTRY_BYTES


def parse_definition(opcode: int, content: memoryview) -> Schema | Channel:
    """A Schema or Channel record from its content alone (bytes after its fields are ignored)."""
    stream = ReadDataStream(BytesIO(content))
    try:
        return Schema.read(stream) if opcode == OPCODE_SCHEMA else Channel.read(stream)
    except (EndOfFile, struct.error, UnicodeDecodeError) as err:
        kind = "schema" if opcode == OPCODE_SCHEMA else "channel"
        raise DamageError(f"{kind} record is shorter than its fields ({type(err).__name__})") from None


def _messages(data: memoryview, channel_ids: frozenset[int]) -> ChunkMessages:
    out = ChunkMessages()
    out.channels = []
    pos, size = 0, len(data)
    unpack_prefix, unpack_message = RECORD_PREFIX.unpack_from, MESSAGE_FIXED.unpack_from
    while pos < size:
        if pos + RECORD_PREFIX.size > size:
            raise DamageError("record header inside the chunk runs past its end")
        opcode, length = unpack_prefix(data, pos)
        pos += RECORD_PREFIX.size
        if pos + length > size:
            raise DamageError("record inside the chunk runs past its end")
        if opcode == OPCODE_MESSAGE:
            if length < MESSAGE_FIXED.size:
                raise DamageError("message record inside the chunk is shorter than its header")
            channel_id, _, log_time, _ = unpack_message(data, pos)
            if channel_id in channel_ids:
                out.append((log_time, channel_id, data[pos + MESSAGE_FIXED.size : pos + length]))
        elif opcode == OPCODE_CHANNEL:  # a few per file: parsed, for the reader's check against its summary
            out.channels.append(cast(Channel, parse_definition(opcode, data[pos : pos + length])))
        pos += length
    out.sort(key=itemgetter(0))
    return out


def chunk_loader(fd: int, chunk_indexes: Sequence[ChunkIndex], channel_ids: frozenset[int]) -> Prefetcher:
    """A prefetcher of ``chunk_indexes``' messages (``get(i)`` for the i-th), loaded in that order."""
    return Prefetcher(
        chunk_indexes, lambda index: load_chunk(fd, index, channel_ids), lambda index: index.uncompressed_size
    )
