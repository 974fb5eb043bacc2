"""MCAP chunks decompressed ahead on worker threads (Prefetcher), messages as views, damage raised."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from pipeline.errors import DamageError
from pipeline.readers import _prefetch
from pipeline.readers._mcap_chunks import MAX_CHUNK_BYTES, chunk_data, chunk_loader, load_chunk

N_MESSAGES = 60


def _write(path: Path, compression: CompressionType) -> Path:
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=1024, compression=compression, enable_crcs=True)
        writer.start(profile="", library="test")
        channels = [writer.register_channel(f"/t{i}", "", writer.register_schema("s", "", b"")) for i in range(2)]
        for k in range(N_MESSAGES):
            # log times interleave across channels; payload sizes vary so chunks hold different counts
            writer.add_message(channels[k % 2], log_time=1000 + 7 * k, data=bytes([k]) * (100 + 50 * (k % 7)),
                               publish_time=0, sequence=k)  # fmt: skip
        writer.finish()
    return path


def _summary(path: Path):
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    return sorted(summary.chunk_indexes, key=lambda ci: ci.message_start_time), summary


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_loaded_chunks_hold_the_same_messages_as_mcaps_reader(tmp_path: Path, compression) -> None:
    path = _write(tmp_path / "a.mcap", compression)
    chunks, summary = _summary(path)
    assert len(chunks) > 5
    with path.open("rb") as stream:
        expected = [(m.log_time, m.channel_id, m.data) for _, _, m in make_reader(stream).iter_messages()]
    with path.open("rb") as stream:
        loader = chunk_loader(stream.fileno(), chunks, frozenset(summary.channels))
        try:
            got = [(t, c, bytes(d)) for i in range(len(chunks)) for t, c, d in loader.get(i)]
        finally:
            loader.close()
    assert got == expected
    # only the asked-for channels, as views into the decompressed chunk
    with path.open("rb") as stream:
        first = load_chunk(stream.fileno(), chunks[0], frozenset([min(summary.channels)]))
    assert first and {c for _, c, _ in first} == {min(summary.channels)}
    assert all(isinstance(d, memoryview) for _, _, d in first)


def test_prefetch_is_bounded_in_bytes_and_out_of_turn_chunks_still_load(tmp_path: Path, monkeypatch) -> None:
    path = _write(tmp_path / "a.mcap", CompressionType.ZSTD)
    chunks, summary = _summary(path)
    monkeypatch.setattr(_prefetch, "PREFETCH_BYTES", 1)  # at least the next chunk, nothing more
    with path.open("rb") as stream:
        loader = chunk_loader(stream.fileno(), chunks, frozenset(summary.channels))
        try:
            loader.get(0)
            assert loader.pending() == [1]
            monkeypatch.setattr(_prefetch, "PREFETCH_BYTES", 10**9)
            monkeypatch.setattr(_prefetch, "PREFETCH_MAX_AHEAD", 3)
            loader.get(1)
            assert loader.pending() == [2, 3, 4]
            late = loader.get(len(chunks) - 1)
            early = loader.get(2)  # never submitted ahead now: loaded on the spot
            assert [t for t, _, _ in early] == sorted(t for t, _, _ in early)
            assert late[-1][0] == 1000 + 7 * (N_MESSAGES - 1)
        finally:
            loader.close()


def test_a_damaged_chunk_raises_with_its_cause(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.mcap", CompressionType.NONE)
    chunks, summary = _summary(path)
    data = bytearray(path.read_bytes())
    data[chunks[1].chunk_start_offset + chunks[1].chunk_length - 3] ^= 0xFF  # a payload byte: CRC fails
    path.write_bytes(bytes(data))
    with path.open("rb") as stream:
        fd = stream.fileno()
        assert load_chunk(fd, chunks[0], frozenset(summary.channels))
        with pytest.raises(DamageError, match="CRC mismatch"):
            load_chunk(fd, chunks[1], frozenset(summary.channels))
        elsewhere = dataclasses.replace(chunks[2], chunk_start_offset=chunks[2].chunk_start_offset + 1)
        with pytest.raises(DamageError, match="points at a record of opcode"):
            load_chunk(fd, elsewhere, frozenset(summary.channels))


@pytest.mark.parametrize("fmt", ["mcap-ros2", "ros1-bag"])
def test_closing_a_recording_mid_read_stops_its_loader_threads(fmt: str, sample_recordings) -> None:
    import threading

    from pipeline.readers import open_recording

    def loaders() -> list[threading.Thread]:
        return [t for t in threading.enumerate() if t.name.startswith("armpipe-chunk")]

    before = len(loaders())
    with open_recording(sample_recordings[fmt]) as reader:
        messages = reader.raw_messages()
        for _ in range(5):
            next(messages)
        assert len(loaders()) > before
    assert len(loaders()) == before
    del messages


def test_records_that_do_not_fit_their_chunk_are_damage() -> None:
    import struct

    from pipeline.readers._mcap_chunks import _messages

    message = struct.pack("<BQHIQQ", 0x05, 22 + 3, 1, 0, 7, 7) + b"abc"
    assert [(t, c, bytes(d)) for t, c, d in _messages(memoryview(message), frozenset([1]))] == [(7, 1, b"abc")]
    with pytest.raises(DamageError, match="runs past"):
        _messages(memoryview(message[:-1]), frozenset([1]))
    short = struct.pack("<BQ", 0x05, 4) + b"\x01\x00\x00\x00"
    with pytest.raises(DamageError, match="shorter than its header"):
        _messages(memoryview(short), frozenset([1]))


def _chunk_content(compression: str, records: bytes, claimed_size: int) -> memoryview:
    """A chunk record's content (what follows its opcode and length): times, sizes, CRC 0, compression, data."""
    name = compression.encode()
    fixed = struct.pack("<QQQI", 0, 0, claimed_size, 0) + struct.pack("<I", len(name)) + name
    return memoryview(fixed + struct.pack("<Q", len(records)) + records)


def test_a_chunk_that_would_decompress_past_what_its_record_claims_is_damage_not_memory() -> None:
    """A decompression bomb is refused before it is allocated: python-zstandard allocates what a frame header
    declares (whatever max_output_size says), lz4 output stops one byte past the claimed size, and no chunk
    may claim more than MAX_CHUNK_BYTES."""
    zeros = bytes(8 << 20)
    with pytest.raises(DamageError, match="zstd frame declares 8388608 bytes, its record 1000"):
        chunk_data(_chunk_content("zstd", zstandard.ZstdCompressor().compress(zeros), 1000))
    with pytest.raises(DamageError, match="decompressed to 1001 bytes, expected 1000"):
        chunk_data(_chunk_content("lz4", lz4.frame.compress(zeros), 1000))
    unsized = zstandard.ZstdCompressor(write_content_size=False).compress(b"x" * 100)
    with pytest.raises(DamageError, match="more than the 2048 MiB read at once"):
        chunk_data(_chunk_content("zstd", unsized, MAX_CHUNK_BYTES + 1))
    # honest chunks of each kind still decompress, sized or not
    assert bytes(chunk_data(_chunk_content("zstd", unsized, 100))) == b"x" * 100
    assert bytes(chunk_data(_chunk_content("zstd", zstandard.ZstdCompressor().compress(zeros), len(zeros)))) == zeros
    assert bytes(chunk_data(_chunk_content("lz4", lz4.frame.compress(zeros), len(zeros)))) == zeros


class _Payloads:
    """A stand-in storage source: a few raw payloads on one topic."""

    path = Path("stub.db3")

    def __init__(self, payloads: list[bytes]) -> None:
        self.payloads = payloads

    def channels(self) -> list:
        return []

    def raw(self, topics):
        for i, data in enumerate(self.payloads):
            yield 1000 + i, "/t", memoryview(data)

    def close(self) -> None:
        pass


def test_a_rosbag2_message_that_decompresses_past_the_limit_is_skipped_and_counted(monkeypatch) -> None:
    """rosbag2's per-message zstd: a payload decompressing to more than MAX_MESSAGE_BYTES is skipped as
    damaged after at most one byte past the limit, the others come through whole."""
    from pipeline.readers import _rosbag2
    from pipeline.readers._base import Damage

    monkeypatch.setattr(_rosbag2, "MAX_MESSAGE_BYTES", 1 << 20)
    compress = zstandard.ZstdCompressor(write_content_size=False).compress
    payloads = [compress(b"ok" * 100), compress(bytes(64 << 20)), compress(b"x" * (1 << 20))]
    damage = Damage()
    out = list(_rosbag2._MessageCompressed(_Payloads(payloads), damage).raw(None))
    assert [(t, bytes(d)) for t, _, d in out] == [(1000, b"ok" * 100), (1002, b"x" * (1 << 20))]
    assert damage.skipped == {"/t": 1}
    assert any("decompresses to more than 1 MiB" in p for p in damage.problems), damage.problems


def test_a_ros1_bag_chunk_decompresses_to_at_most_one_byte_past_its_limit() -> None:
    """ROS 1 bag chunks (bz2, lz4, none) through the bounded decompressor: rosbags' own have no bound."""
    import bz2

    from pipeline.readers._ros1bag import bounded_decompress

    zeros = bytes(8 << 20)
    unsized_lz4 = lz4.frame.compress(zeros, store_size=False)
    for name, packed in (("bz2", bz2.compress(zeros)), ("lz4", unsized_lz4)):
        assert bounded_decompress(name, packed, len(zeros)) == zeros
        with pytest.raises(DamageError, match="chunk decompresses to more than 1 MiB"):
            bounded_decompress(name, packed, 1 << 20)
    sized_lz4 = lz4.frame.compress(zeros, store_size=True)  # as roslz4 writes them: refused before decompressing
    assert bounded_decompress("lz4", sized_lz4, len(zeros)) == zeros
    with pytest.raises(DamageError, match="lz4 frame declares 8388608 bytes, more than 1 MiB"):
        bounded_decompress("lz4", sized_lz4, 1 << 20)
    assert bounded_decompress("none", b"abc", 1) == b"abc"  # stored: nothing to decompress
    with pytest.raises(DamageError, match="compression 'zip' is not supported"):
        bounded_decompress("zip", b"abc")
