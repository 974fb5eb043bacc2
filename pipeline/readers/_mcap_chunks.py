"""Loading MCAP chunks off the reading thread, without copying their messages.

``mcap``'s ``breakup_chunk`` decompresses a chunk, checks its CRC with ``zlib`` and copies every message's
payload out of the decompressed buffer into its own ``bytes``. For a recording of raw images that is
three passes over gigabytes on one thread, most of it while holding the GIL. Here a chunk record is read
with ``os.pread`` (no shared file position, so any thread may read), decompressed (``zstandard`` and ``lz4``
release the GIL), checked with ISA-L's CRC32 (several times zlib's speed, also without the GIL) and split
into messages that are ``memoryview`` slices of the decompressed buffer. ``ChunkLoader`` runs that on two
worker threads a few chunks ahead of the consumer, bounded in bytes, so decompression of the next chunks
overlaps everything done with the current one.

The record layouts are the MCAP specification's (https://mcap.dev/spec): a chunk is
``start u64, end u64, uncompressed_size u64, uncompressed_crc u32, compression str, records bytes`` and
inside it only Schema, Channel and Message records appear; messages are
``channel_id u16, sequence u32, log_time u64, publish_time u64, data``.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from operator import itemgetter

import lz4.frame
import zstandard
from isal import isal_zlib
from mcap.exceptions import McapError
from mcap.records import ChunkIndex

OPCODE_MESSAGE = 0x05
RECORD_PREFIX = struct.Struct("<BQ")  # opcode, content length
CHUNK_FIXED = struct.Struct("<QQQI")  # message start, message end, uncompressed size, uncompressed crc
MESSAGE_FIXED = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")

PREFETCH_BYTES = 64 * 1024 * 1024  # decompressed bytes loaded ahead of the consumer (at least one chunk)
LOADER_THREADS = 2

# (log_time_ns, channel_id, payload) for one message of a chunk
ChunkMessage = tuple[int, int, memoryview]


def _decompress(compression: str, data: memoryview, size: int) -> bytes | memoryview:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise McapError(f"unsupported chunk compression {compression!r}")


def load_chunk(fd: int, chunk_index: ChunkIndex, channel_ids: frozenset[int]) -> list[ChunkMessage]:
    """The messages on ``channel_ids`` of one chunk, sorted by log time; raises McapError (or the
    decompressor's own error) for a damaged chunk."""
    record = memoryview(os.pread(fd, chunk_index.chunk_length, chunk_index.chunk_start_offset))
    if len(record) < chunk_index.chunk_length:
        raise McapError("chunk record runs past the end of the file")
    _, length = RECORD_PREFIX.unpack_from(record, 0)
    pos = RECORD_PREFIX.size
    end = pos + length
    if end > len(record):
        raise McapError("chunk record length exceeds its index entry")
    _, _, uncompressed_size, crc = CHUNK_FIXED.unpack_from(record, pos)
    pos += CHUNK_FIXED.size
    (name_len,) = U32.unpack_from(record, pos)
    pos += U32.size
    compression = bytes(record[pos : pos + name_len]).decode("utf-8")
    pos += name_len
    (records_len,) = U64.unpack_from(record, pos)
    pos += U64.size
    if pos + records_len > end:
        raise McapError("chunk records length exceeds the chunk record")
    data = _decompress(compression, record[pos : pos + records_len], uncompressed_size)
    if len(data) != uncompressed_size:
        raise McapError(f"chunk decompressed to {len(data)} bytes, expected {uncompressed_size}")
    if crc != 0:
        actual = isal_zlib.crc32(data)
        if actual != crc:
            raise McapError(f"chunk CRC mismatch: expected {crc}, computed {actual}")
    return _messages(memoryview(data), channel_ids)


def _messages(data: memoryview, channel_ids: frozenset[int]) -> list[ChunkMessage]:
    out: list[ChunkMessage] = []
    pos, size = 0, len(data)
    unpack_prefix, unpack_message = RECORD_PREFIX.unpack_from, MESSAGE_FIXED.unpack_from
    while pos < size:
        opcode, length = unpack_prefix(data, pos)
        pos += RECORD_PREFIX.size
        if pos + length > size:
            raise McapError("record inside the chunk runs past its end")
        if opcode == OPCODE_MESSAGE:
            channel_id, _, log_time, _ = unpack_message(data, pos)
            if channel_id in channel_ids:
                out.append((log_time, channel_id, data[pos + MESSAGE_FIXED.size : pos + length]))
        pos += length
    out.sort(key=itemgetter(0))
    return out


class ChunkLoader:
    """Loads ``chunk_indexes`` in the given order on worker threads, up to ``PREFETCH_BYTES`` ahead.

    ``get(i)`` returns chunk i's messages (raising what loading it raised); chunks are expected to be asked
    for in order, as the log-time merge does, and one asked for out of turn is loaded then and there.
    """

    def __init__(self, fd: int, chunk_indexes: Sequence[ChunkIndex], channel_ids: frozenset[int]) -> None:
        self._fd = fd
        self._chunks = chunk_indexes
        self._channel_ids = channel_ids
        self._pool = ThreadPoolExecutor(max_workers=LOADER_THREADS, thread_name_prefix="armpipe-chunk")
        self._futures: dict[int, Future[list[ChunkMessage]]] = {}
        self._next = 0  # the next chunk to submit

    def _submit_ahead(self, current: int) -> None:
        self._next = max(self._next, current)
        ahead = sum(self._chunks[i].uncompressed_size for i in self._futures if i > current)
        while self._next < len(self._chunks) and (self._next <= current + 1 or ahead < PREFETCH_BYTES):
            index = self._chunks[self._next]
            self._futures[self._next] = self._pool.submit(load_chunk, self._fd, index, self._channel_ids)
            if self._next > current:
                ahead += index.uncompressed_size
            self._next += 1

    def get(self, i: int) -> list[ChunkMessage]:
        self._submit_ahead(i)
        future = self._futures.pop(i, None)
        if future is None:
            return load_chunk(self._fd, self._chunks[i], self._channel_ids)
        return future.result()

    def close(self) -> None:
        for future in self._futures.values():
            future.cancel()
        self._futures.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)
