"""pipeline.readers._ros1bag: a ROS 1 bag with a damaged chunk, chunks overlapping in time, no index, or a
recorder killed before its index reads what survives, in log-time order, and says what was lost."""

from __future__ import annotations

from pathlib import Path

import pytest
from recording_damage import messages_per_topic, topic_counts
from recording_writers import write_recording

from pipeline.readers import open_recording


def test_a_damaged_bag_chunk_is_skipped_and_the_rest_read(tmp_path: Path, sample_events) -> None:
    path = write_recording(sample_events, tmp_path / "plain.bag", "ros1-bag", compression="lz4")
    with open_recording(path) as reader:
        source = reader._sources[0]  # the chunk positions come from the bag's own index
        chunk = sorted(source._reader.chunks.values(), key=lambda c: c.datapos)[3]
    data = bytearray(path.read_bytes())
    data[chunk.datapos : chunk.datapos + 16] = b"\xff" * 16  # break the lz4 frame header
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(bytes(data))
    with open_recording(damaged) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert reader.truncated
        assert any("chunk at byte" in p and "messages are lost" in p for p in reader.problems)
    expected = [(e.topic, e.log_time_ns) for e in sample_events]
    assert 0 < len(expected) - len(got) < len(expected) / 4
    assert set(got) <= set(expected)


def test_a_bag_whose_chunks_overlap_in_time_reads_in_order_with_a_damaged_chunk(tmp_path: Path, sample_events) -> None:
    """Chunks written out of time order overlap, so reading evicts and reloads chunks (the prefetcher
    follows that schedule); a damaged chunk among them is reported once and the rest all come back."""
    import random

    from pipeline.readers._ros1bag import CHUNK_CACHE_SIZE, _chunk_schedule

    shuffled = list(sample_events)
    random.Random(5).shuffle(shuffled)
    path = write_recording(shuffled, tmp_path / "overlap.bag", "ros1-bag", compression="lz4", chunk_bytes=20_000)
    with open_recording(path) as reader:
        source = reader._sources[0]
        assert len(source._reader.chunks) > 2 * CHUNK_CACHE_SIZE
        entries = sorted(e for index in source._reader.indexes.values() for e in index)
        loads, _ = _chunk_schedule(entries)
        assert len(loads) > len(set(loads))  # chunks are reloaded
        chunk = sorted(source._reader.chunks.values(), key=lambda c: c.datapos)[2]
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
    expected = sorted((e.topic, e.log_time_ns) for e in sample_events)
    assert sorted(got) == expected and [t for _, t in got] == sorted(t for _, t in got)

    data = bytearray(path.read_bytes())
    data[chunk.datapos : chunk.datapos + 16] = b"\xff" * 16
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(bytes(data))
    with open_recording(damaged) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        lost = [p for p in reader.problems if "messages are lost" in p]
    assert len(lost) == 1
    assert set(got) < set(expected) and len(got) > len(expected) / 2
    assert [t for _, t in got] == sorted(t for _, t in got)


def test_an_unindexed_bag_is_read_by_scanning(tmp_path: Path, sample_events) -> None:
    path = write_recording(sample_events, tmp_path / "unindexed.bag", "ros1-bag")
    data = bytearray(path.read_bytes())
    marker = data.index(b"index_pos=") + len(b"index_pos=")
    data[marker : marker + 8] = bytes(8)  # what a recorder that was killed leaves behind
    path.write_bytes(bytes(data))
    with open_recording(path) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert any("never written" in p for p in reader.problems)
    assert got == [(e.topic, e.log_time_ns) for e in sample_events]


def test_a_killed_recorders_bag_is_counted_from_its_index_data(
    tmp_path: Path, sample_events, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bag whose recorder was killed: no index section and index_pos 0, but Index Data records after each
    chunk. Its topic counts come from those, decompressing only the chunks that hold a connection record and
    the last one (before: every chunk, then every chunk again for the messages). Cut inside a later chunk, it
    counts what it reads."""
    from rosbags.rosbag1 import Reader

    from pipeline.readers import _ros1bag

    whole = write_recording(sample_events, tmp_path / "whole.bag", "ros1-bag", compression="lz4")
    truth = topic_counts(whole)
    with Reader(whole) as intact:
        chunks = len(intact.chunk_infos)
    data = bytearray(whole.read_bytes())
    marker = data.index(b"index_pos=") + len(b"index_pos=")
    index_pos = int.from_bytes(data[marker : marker + 8], "little")
    data[marker : marker + 8] = bytes(8)
    killed = tmp_path / "killed.bag"
    killed.write_bytes(bytes(data[:index_pos]))  # the index section never written
    decompressed: list[int] = []
    original = _ros1bag.bounded_decompress
    monkeypatch.setattr(
        _ros1bag, "bounded_decompress", lambda *args, **kw: decompressed.append(1) or original(*args, **kw)
    )
    with open_recording(killed) as reader:
        topics = {name: (info.msgtype, info.count) for name, info in reader.topics().items()}
        counting = len(decompressed)
        read = messages_per_topic(reader)
        assert any("never written" in p for p in reader.problems)
    assert topics == truth and read == {name: count for name, (_, count) in truth.items()}
    assert chunks > 10 and counting <= len(truth) + 1 < chunks
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bytes(data[: index_pos * 2 // 3]))
    with open_recording(cut) as reader:
        counts = {name: info.count for name, info in reader.topics().items()}
        read = messages_per_topic(reader)
    assert {name: count for name, count in counts.items() if count} == read
    assert 0 < sum(read.values()) < len(sample_events)
