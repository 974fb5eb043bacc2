"""pipeline.readers._rosbag2: real rosbag2 recordings agree with their metadata; split and multi-file bags merge
in log-time order; missing, unreadable or repeated storage files; zstd per message and per file (a bomb refused);
rosbags' own MCAP storage; broken layouts in one line."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from recording_writers import Builder, metadata_topics, storage_file, write_recording

from pipeline.errors import RecordingError
from pipeline.readers import open_recording


def test_rosbag2_fixtures_agree_with_their_metadata(rosbag2_fixtures: list[Path]) -> None:
    for folder in rosbag2_fixtures:
        declared = metadata_topics(folder)
        with open_recording(folder) as reader:
            topics = {name: (info.msgtype, info.count) for name, info in reader.topics().items()}
            counted: dict[str, int] = {}
            for topic, _, _ in reader.raw_messages():
                counted[topic] = counted.get(topic, 0) + 1
            decoded = sum(1 for _ in reader.messages())
            assert reader.problems == [], folder.name
        assert topics == declared, folder.name
        assert {name: counted.get(name, 0) for name in declared} == {n: c for n, (_, c) in declared.items()}
        assert decoded == sum(c for _, c in declared.values())


def test_split_rosbag2_is_merged_across_files_in_log_time_order(rosbag2_fixtures: list[Path]) -> None:
    folder = next((f for f in rosbag2_fixtures if len(list(f.glob("*.mcap"))) > 1), None)
    if folder is None:
        pytest.skip("no split rosbag2 fixture")
    with open_recording(folder) as reader:
        times = [log_time for _, log_time, _ in reader.raw_messages()]
    assert len(times) == sum(c for _, c in metadata_topics(folder).values())
    assert times == sorted(times)


def test_rosbag2_metadata_file_opens_its_directory(rosbag2_fixtures: list[Path]) -> None:
    with open_recording(rosbag2_fixtures[0] / "metadata.yaml") as reader:
        assert reader.path == rosbag2_fixtures[0]


def _merge_rosbag2(first: Path, second: Path, target: Path) -> Path:
    """One rosbag2 directory holding the storage files of two (their time ranges overlap)."""
    target.mkdir()
    infos = []
    for folder in (first, second):
        for file in folder.glob("*.db3"):
            shutil.copy(file, target / file.name)
        infos.append(yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
    merged = infos[0]
    merged["relative_file_paths"] = [p for info in infos for p in info["relative_file_paths"]]
    merged["files"] = [f for info in infos for f in info.get("files", [])]
    counts = {t["topic_metadata"]["name"]: 0 for t in merged["topics_with_message_count"]}
    for info in infos:
        for t in info["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] += t["message_count"]
    for t in merged["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    merged["message_count"] = sum(counts.values())
    (target / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": merged}))
    return target


def test_multi_file_sqlite3_rosbag2_is_merged_in_log_time_order(tmp_path: Path, sample_events) -> None:
    even, odd = sample_events[::2], sample_events[1::2]
    first = write_recording(even, tmp_path / "a", "rosbag2-sqlite3")
    second = write_recording(odd, tmp_path / "b", "rosbag2-sqlite3")
    (second / "b.db3").rename(second / "b_1.db3")
    info = yaml.safe_load((second / "metadata.yaml").read_text())
    info["rosbag2_bagfile_information"]["relative_file_paths"] = ["b_1.db3"]
    (second / "metadata.yaml").write_text(yaml.safe_dump(info))
    merged = _merge_rosbag2(first, second, tmp_path / "merged")
    with open_recording(merged) as reader:
        assert reader.format == "rosbag2-sqlite3"
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert reader.problems == []
    assert got == [(e.topic, e.log_time_ns) for e in sample_events]


def test_a_missing_storage_file_loses_its_messages_and_says_so(tmp_path: Path, sample_events) -> None:
    folder = write_recording(sample_events, tmp_path / "rec", "rosbag2-sqlite3")
    info = yaml.safe_load((folder / "metadata.yaml").read_text())
    info["rosbag2_bagfile_information"]["relative_file_paths"].append("rec_1.db3")
    (folder / "metadata.yaml").write_text(yaml.safe_dump(info))
    with open_recording(folder) as reader:
        assert len(list(reader.raw_messages())) == len(sample_events)
        assert reader.truncated
        assert any("rec_1.db3" in p and "missing" in p for p in reader.problems)


def _rosbag2_of_parts(parts: list[Path], target: Path) -> Path:
    """One rosbag2 directory listing the storage files of several (one file each), counts summed."""
    target.mkdir()
    infos = []
    for folder in parts:
        shutil.copy(storage_file(folder), target / storage_file(folder).name)
        infos.append(yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
    merged = infos[0]
    merged["relative_file_paths"] = [storage_file(folder).name for folder in parts]
    merged.pop("files", None)
    counts = {t["topic_metadata"]["name"]: 0 for t in merged["topics_with_message_count"]}
    for info in infos:
        for t in info["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] += t["message_count"]
    for t in merged["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    merged["message_count"] = sum(counts.values())
    (target / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": merged}))
    return target


@pytest.mark.parametrize("fmt", ["rosbag2-sqlite3", "rosbag2-mcap"])
def test_one_unreadable_storage_file_of_three_loses_only_its_own_messages(
    tmp_path: Path, sample_events, fmt: str
) -> None:
    """(before: the whole recording failed with the bad file's error)"""
    parts = [write_recording(sample_events[i::3], tmp_path / f"part{i}", fmt) for i in range(3)]
    folder = _rosbag2_of_parts(parts, tmp_path / "rec")
    bad = folder / storage_file(parts[1]).name
    bad.write_bytes(bytes(np.random.default_rng(3).integers(0, 256, 5000, dtype=np.uint8)))
    with open_recording(folder) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert reader.truncated
        lost = [p for p in reader.problems if p.startswith(f"storage file {bad.name} cannot be read (")]
        assert len(lost) == 1 and lost[0].endswith("its messages are lost")
    kept = sample_events[0::3] + sample_events[2::3]
    assert got == sorted(((e.topic, e.log_time_ns) for e in kept), key=lambda item: item[1])


def test_when_no_storage_file_is_readable_the_error_names_each(tmp_path: Path, sample_events) -> None:
    parts = [write_recording(sample_events[i::2], tmp_path / f"part{i}", "rosbag2-sqlite3") for i in range(2)]
    folder = _rosbag2_of_parts(parts, tmp_path / "rec")
    for part in parts:
        (folder / storage_file(part).name).write_bytes(b"garbage" * 100)
    with pytest.raises(RecordingError, match=r"no storage file is readable \(part0\.db3: not an SQLite .*part1\.db3"):
        open_recording(folder)


def test_a_storage_file_listed_twice_is_read_once(tmp_path: Path, sample_recordings, sample_events) -> None:
    """(before: every message came back twice)"""
    folder = tmp_path / "rec"
    shutil.copytree(sample_recordings["rosbag2-sqlite3"], folder)
    info = yaml.safe_load((folder / "metadata.yaml").read_text())
    files = info["rosbag2_bagfile_information"]["relative_file_paths"]
    info["rosbag2_bagfile_information"]["relative_file_paths"] = files + files
    (folder / "metadata.yaml").write_text(yaml.safe_dump(info))
    with open_recording(folder) as reader:
        got = [(topic, log_time) for topic, log_time, _ in reader.raw_messages()]
        assert sum(i.count for i in reader.topics().values()) == len(sample_events)
        assert any("more than once" in p and files[0] in p for p in reader.problems)
        assert not reader.truncated
    assert got == [(e.topic, e.log_time_ns) for e in sample_events]


def _zstd_rosbag2(path: Path, sample_events, mode: str) -> Path:
    """``sample_events`` as a rosbag2 sqlite3 directory at ``path``, zstd-compressed per ``mode`` ("file" or
    "message") by rosbags' writer."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Bag2Writer

    builder = Builder(ros1=False)
    writer = Bag2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    writer.set_compression(CompressionMode[mode.upper()], CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for event in sample_events:
            if event.topic not in connections:
                connections[event.topic] = writer.add_connection(event.topic, event.msgtype, typestore=builder.store)
            writer.write(connections[event.topic], event.log_time_ns, builder.serialize(event))
    return path


def test_garbage_per_message_zstd_skips_that_message_and_counts_it(tmp_path: Path, sample_events) -> None:
    """(before: the ZstdError escaped, an internal error)"""
    import sqlite3

    path = _zstd_rosbag2(tmp_path / "compressed", sample_events, "message")
    with sqlite3.connect(storage_file(path)) as connection:
        topic, log_time = connection.execute(
            "SELECT topics.name, timestamp FROM messages JOIN topics ON topics.id = topic_id WHERE messages.id = 7"
        ).fetchone()
        connection.execute("UPDATE messages SET data = ? WHERE id = 7", (b"\x28\xb5\x2f\xfd" + b"\xff" * 20,))
    with open_recording(path) as reader:
        got = [(t, lt) for t, lt, _ in reader.raw_messages()]
        assert reader.skipped_messages == {topic: 1} and reader.truncated
        assert any(p.startswith(f"topic {topic}: 1 messages do not decompress") for p in reader.problems)
        assert len(list(reader.messages())) == len(sample_events) - 1
    assert got == [(e.topic, e.log_time_ns) for e in sample_events if (e.topic, e.log_time_ns) != (topic, log_time)]


@pytest.mark.parametrize("mode", ["message", "file"])
def test_zstd_compressed_rosbag2_reads_back(tmp_path: Path, sample_events, mode: str) -> None:
    path = _zstd_rosbag2(tmp_path / "compressed", sample_events, mode)
    with open_recording(path) as reader:
        raw = [bytes(data) for _, _, data in reader.raw_messages()]
    builder = Builder(ros1=False)
    assert raw == [builder.serialize(e) for e in sample_events]


def _per_file_compressed_bag(path: Path, sample_events) -> Path:
    """A rosbag2 sqlite3 directory of ``sample_events`` compressed per file: its one storage file."""
    (storage,) = _zstd_rosbag2(path, sample_events, "file").glob("*.zstd")
    return storage


@pytest.mark.parametrize("declared", [True, False])
def test_a_per_file_zstd_bomb_is_refused_not_written_out(
    tmp_path: Path, sample_events, monkeypatch: pytest.MonkeyPatch, declared: bool
) -> None:
    """A rosbag2 storage file compressed per file is decompressed into a temporary folder; one whose output
    would leave less than 1 GiB free there (256 MiB of zeros here, against room for 64 MiB) is refused with a
    one-line error naming it, and nothing of it is left behind (before: written until the disk was full)."""
    import tempfile

    import zstandard

    from pipeline.readers import _rosbag2

    storage = _per_file_compressed_bag(tmp_path / "bag", sample_events)
    zeros = bytes(256 << 20)
    if declared:  # the frame header says how big it is: refused before anything is written
        storage.write_bytes(zstandard.ZstdCompressor().compress(zeros))
    else:  # a stream without its size: stopped when the output reaches the limit
        with storage.open("wb") as out, zstandard.ZstdCompressor().stream_writer(out, closefd=False) as sink:
            sink.write(zeros)
        assert zstandard.frame_content_size(storage.read_bytes()[:18]) == -1
    assert storage.stat().st_size < 1 << 20
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.setattr(_rosbag2, "room_for_output", lambda folder: 64 << 20)
    with pytest.raises(RecordingError) as caught:
        open_recording(tmp_path / "bag")
    text = str(caught.value)
    assert storage.name in text and "decompresses to more than the 64 MiB" in text and "\n" not in text
    assert list(scratch.iterdir()) == []
    monkeypatch.setattr(_rosbag2, "room_for_output", lambda folder: 512 << 20)  # room enough: it decompresses
    with pytest.raises(RecordingError, match=r"not a") as caught:  # (256 MiB of zeros are no sqlite3 file)
        open_recording(tmp_path / "bag")
    assert "decompresses to more" not in str(caught.value)


def test_a_genuine_per_file_compressed_bag_fits_the_room_it_is_given(
    tmp_path: Path, sample_events, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pipeline.readers import _rosbag2

    _per_file_compressed_bag(tmp_path / "bag", sample_events)
    monkeypatch.setattr(_rosbag2, "room_for_output", lambda folder: 16 << 20)
    with open_recording(tmp_path / "bag") as reader:
        assert sum(1 for _ in reader.raw_messages()) == len(sample_events)


def test_rosbag2_with_rosbags_own_mcap_storage_reads_back(tmp_path: Path, sample_events) -> None:
    path = write_recording(sample_events, tmp_path / "r2", "rosbag2-mcap", rosbags_mcap=True)
    with open_recording(path) as reader:
        assert [(m.topic, m.log_time_ns) for m in reader.messages()] == [
            (e.topic, e.log_time_ns) for e in sample_events
        ]
        assert reader.problems == []


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ("just: [unclosed", "not valid YAML"),
        ("other: 1\n", "no rosbag2_bagfile_information"),
        (
            "rosbag2_bagfile_information: {storage_identifier: leveldb, relative_file_paths: [x]}\n",
            "storage 'leveldb' is not supported",
        ),
        (
            "rosbag2_bagfile_information: {storage_identifier: sqlite3, relative_file_paths: [gone.db3]}\n",
            "none of the storage files",
        ),
    ],
)
def test_broken_rosbag2_layouts_raise_one_line_errors(tmp_path: Path, metadata: str, match: str) -> None:
    (tmp_path / "metadata.yaml").write_text(metadata)
    with pytest.raises(RecordingError, match=match) as info:
        open_recording(tmp_path)
    assert "\n" not in str(info.value)
