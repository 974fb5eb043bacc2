"""Readers: every format reads back the same stream; real rosbag2 fixtures agree with their metadata;
bad inputs give one-line RecordingErrors; damaged files give their readable part and say what was lost."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
from recording_damage import damaged_copy, in_order_within, messages_per_topic, topic_counts
from recording_writers import (
    FORMATS,
    MESSAGE_JOINT_ORDER,
    TOPICS,
    Builder,
    Event,
    metadata_topics,
    recording_path,
    storage_file,
    write_recording,
)

from pipeline.errors import DecodeError, RecordingError
from pipeline.readers import RecordingReader, find_recordings, open_recording, recording_name
from pipeline.readers.messages import (
    camera_model,
    header_stamp_ns,
    image_to_array,
    joint_positions,
    point_xyz,
    tf_edges,
)

MCAP_FORMATS = ("mcap-ros2", "mcap-ros1", "rosbag2-mcap")


def _content(msgtype: str, msg: Any) -> Any:
    """What a message carries, through pipeline.readers.messages (so ROS 1 / ROS 2 differences vanish)."""
    if msgtype == "sensor_msgs/msg/JointState":
        return joint_positions(msg, MESSAGE_JOINT_ORDER).tolist()
    if msgtype == "sensor_msgs/msg/Image":
        return image_to_array(msg).tobytes()
    if msgtype == "sensor_msgs/msg/CompressedImage":
        return (msg.format, bytes(np.asarray(msg.data, dtype=np.uint8)))
    if msgtype == "sensor_msgs/msg/CameraInfo":
        model = camera_model(msg)
        return (model.width, model.height, model.K.tolist(), model.D.tolist(), model.frame_id)
    if msgtype == "geometry_msgs/msg/PointStamped":
        frame, xyz = point_xyz(msg)
        return (frame, xyz.tolist())
    if msgtype == "tf2_msgs/msg/TFMessage":
        return [(e.parent, e.child, np.round(e.child2parent, 12).tolist()) for e in tf_edges(msg)]
    raise AssertionError(msgtype)


def _expected(event: Event) -> Any:
    f = event.fields
    if event.msgtype == "sensor_msgs/msg/JointState":
        return np.asarray(f["position"]).tolist()
    if event.msgtype == "sensor_msgs/msg/Image":
        return np.ascontiguousarray(f["pixels"]).tobytes()
    if event.msgtype == "sensor_msgs/msg/CompressedImage":
        return (f["format"], bytes(f["data"]))
    if event.msgtype == "sensor_msgs/msg/CameraInfo":
        return (f["width"], f["height"], np.reshape(f["k"], (3, 3)).tolist(), list(map(float, f["d"])), f["frame"])
    if event.msgtype == "geometry_msgs/msg/PointStamped":
        return (f["frame"], np.asarray(f["xyz"]).tolist())
    return None


def _stream(reader: RecordingReader) -> list[tuple[str, str, int, int | None, Any]]:
    return [
        (m.topic, m.msgtype, m.log_time_ns, header_stamp_ns(m.msg), _content(m.msgtype, m.msg))
        for m in reader.messages()
    ]


def _stamp(event: Event) -> int | None:
    return event.fields.get("stamp")


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_reads_back_the_written_stream(fmt: str, sample_recordings, sample_events) -> None:
    with open_recording(sample_recordings[fmt]) as reader:
        assert reader.format == fmt
        stream = _stream(reader)
        assert reader.problems == []
        assert not reader.truncated
    assert [(s[0], s[1], s[2], s[3]) for s in stream] == [
        (e.topic, e.msgtype, e.log_time_ns, _stamp(e)) for e in sample_events
    ]
    for (_, msgtype, _, _, content), event in zip(stream, sample_events, strict=True):
        if msgtype != "tf2_msgs/msg/TFMessage":
            assert content == _expected(event)


def test_all_formats_decode_to_identical_streams(sample_recordings) -> None:
    streams = {}
    for fmt, path in sample_recordings.items():
        with open_recording(path) as reader:
            streams[fmt] = _stream(reader)
    reference = streams.pop("mcap-ros2")
    for fmt, stream in streams.items():
        assert stream == reference, fmt


@pytest.mark.parametrize("fmt", FORMATS)
def test_topics_list_normalised_types_and_counts(fmt: str, sample_recordings, sample_events) -> None:
    with open_recording(sample_recordings[fmt]) as reader:
        topics = reader.topics()
    assert {name: (info.msgtype, info.count) for name, info in topics.items()} == {
        topic: (msgtype, sum(e.topic == topic for e in sample_events)) for topic, msgtype in TOPICS.values()
    }
    assert {info.serialization for info in topics.values()} == {"ros1" if "ros1" in fmt else "cdr"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_messages_yields_only_the_requested_topics_in_log_time_order(fmt: str, sample_recordings) -> None:
    wanted = [TOPICS["joint_states"][0], TOPICS["depth"][0]]
    with open_recording(sample_recordings[fmt]) as reader:
        messages = list(reader.messages(wanted))
        raw = list(reader.raw_messages(wanted))
    assert {m.topic for m in messages} == set(wanted)
    assert len(messages) == 130
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times)
    assert [(topic, log_time) for topic, log_time, _ in raw] == [(m.topic, m.log_time_ns) for m in messages]


def test_raw_messages_are_the_serialized_bytes(sample_recordings, sample_events) -> None:
    builder = Builder(ros1=False)
    with open_recording(sample_recordings["mcap-ros2"]) as reader:
        raw = list(reader.raw_messages())
    assert [bytes(data) for _, _, data in raw] == [builder.serialize(e) for e in sample_events]


def test_image_data_is_a_view_of_the_serialized_buffer(sample_recordings) -> None:
    with open_recording(sample_recordings["mcap-ros2"]) as reader:
        message = next(reader.messages([TOPICS["color"][0]]))
    pixels = image_to_array(message.msg)
    assert pixels.base is not None and not pixels.flags.owndata


def _open_files_under(path: Path) -> list[str]:
    """The files below ``path`` (or ``path`` itself) that this process holds open (Linux: /proc/self/fd)."""
    root = os.path.realpath(path)
    held = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # the descriptor listdir itself used, closed since
            continue
        if target == root or target.startswith(root + os.sep):
            held.append(target)
    return held


@pytest.mark.parametrize("fmt", FORMATS)
def test_reader_does_what_its_protocol_says(fmt: str, sample_recordings, sample_events) -> None:
    """Not only the names (a runtime_checkable Protocol checks no more): the reader says its format, lists
    every topic with its count, yields every message with its log time in order, reports an intact file as
    intact, and lets its files go when the ``with`` block ends."""
    path = sample_recordings[fmt]
    assert not _open_files_under(path)
    reader = open_recording(path)
    assert isinstance(reader, RecordingReader)
    with reader as same:
        assert same is reader
        assert (reader.path, reader.format) == (path, fmt)
        expected_counts: dict[str, int] = {}
        for event in sample_events:
            expected_counts[event.topic] = expected_counts.get(event.topic, 0) + 1
        topics = reader.topics()
        assert {name: info.count for name, info in topics.items() if info.count} == expected_counts
        assert [(t, lt) for t, lt, _ in reader.raw_messages()] == [(e.topic, e.log_time_ns) for e in sample_events]
        color = TOPICS["color"][0]
        decoded = list(reader.messages([color]))
        assert [m.log_time_ns for m in decoded] == [e.log_time_ns for e in sample_events if e.topic == color]
        assert all(m.topic == color and m.msgtype == topics[color].msgtype for m in decoded)
        assert (reader.problems, reader.truncated, reader.skipped_messages) == ([], False, {})
        assert _open_files_under(path)
    assert not _open_files_under(path)


@pytest.mark.parametrize(
    ("fmt", "compression"), [("mcap-ros2", "lz4"), ("mcap-ros1", "none"), ("ros1-bag", "bz2"), ("ros1-bag", "none")]
)
def test_every_chunk_compression_reads_back(tmp_path: Path, sample_events, fmt: str, compression: str) -> None:
    path = write_recording(sample_events, recording_path(tmp_path, fmt), fmt, compression=compression)
    with open_recording(path) as reader:
        got = [(m.topic, m.log_time_ns, header_stamp_ns(m.msg)) for m in reader.messages()]
    assert got == [(e.topic, e.log_time_ns, _stamp(e)) for e in sample_events]


@pytest.mark.parametrize(
    "options",
    [{"use_statistics": False}, {"use_statistics": False, "index_types": IndexType.CHUNK}, {"use_chunking": False}],
    ids=["no-statistics", "no-message-index", "unchunked"],
)
def test_mcap_counts_come_from_whatever_index_there_is(tmp_path: Path, sample_events, options: dict) -> None:
    path = write_recording(sample_events, tmp_path / "x.mcap", "mcap-ros2", mcap_options=options)
    with open_recording(path) as reader:
        counts = {name: info.count for name, info in reader.topics().items()}
        got = [(topic, log_time) for topic, log_time, _ in reader.raw_messages()]
        assert reader.problems == []
    assert counts == {topic: sum(e.topic == topic for e in sample_events) for topic, _ in TOPICS.values()}
    assert got == [(e.topic, e.log_time_ns) for e in sample_events]


def test_rosbag2_with_rosbags_own_mcap_storage_reads_back(tmp_path: Path, sample_events) -> None:
    path = write_recording(sample_events, tmp_path / "r2", "rosbag2-mcap", rosbags_mcap=True)
    with open_recording(path) as reader:
        assert [(m.topic, m.log_time_ns) for m in reader.messages()] == [
            (e.topic, e.log_time_ns) for e in sample_events
        ]
        assert reader.problems == []


def _mcap_without_profile(path: Path, encoding: str, schema_encoding: str, text: bytes, name: str) -> Path:
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="")
        channel = writer.register_channel("/x", encoding, writer.register_schema(name, schema_encoding, text))
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    return path


def test_an_mcap_without_profile_is_told_apart_by_message_encoding(tmp_path: Path) -> None:
    text = Builder(ros1=True).store.generate_msgdef("std_msgs/msg/String")[0].encode()
    path = _mcap_without_profile(tmp_path / "ros1.mcap", "ros1", "ros1msg", text, "std_msgs/String")
    with open_recording(path) as reader:
        assert reader.format == "mcap-ros1"
        assert reader.topics()["/x"].msgtype == "std_msgs/msg/String"
    path = _mcap_without_profile(tmp_path / "json.mcap", "json", "jsonschema", b"{}", "Thing")
    with pytest.raises(
        RecordingError, match=r"json\.mcap: MCAP file holds no ROS messages \(message encodings: json\)"
    ):
        open_recording(path)


# -- real rosbag2 recordings ------------------------------------------------------------------------------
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


@pytest.mark.parametrize("fmt", ["mcap-ros2", "ros1-bag"])
def test_a_recording_cut_inside_its_first_chunk_says_it_is_truncated(tmp_path: Path, sample_events, fmt: str) -> None:
    """(before: an MCAP read as a recording with no topics, which ingest reported as missing topics)"""
    whole = write_recording(sample_events, recording_path(tmp_path, fmt), fmt, chunk_bytes=10**8)  # one chunk
    cut = tmp_path / f"cut{whole.suffix}"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    with open_recording(cut) as reader:
        with pytest.raises(RecordingError, match=r"cut\.(mcap|bag): no message is readable: .*truncated or damaged"):
            reader.topics()
        assert list(reader.raw_messages()) == []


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


# -- inputs that are not recordings ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("empty.mcap", b"", "empty file"),
        ("random.mcap", bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8)), "not a recording"),
        ("notes.txt", b"just some text\n", "not a recording"),
        ("fake.bag", b"#ROSBAG V1.2\n" + b"\0" * 100, "not a recording"),
        ("short.mcap", b"\x89MCAP0\r\n\x01", "not a readable MCAP file"),
    ],
)
def test_files_that_are_not_recordings_raise_one_line_errors(tmp_path: Path, name: str, content: bytes, match: str):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=match) as info:
        open_recording(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_a_nonexistent_path_raises_not_found(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"missing\.mcap: not found$"):
        open_recording(tmp_path / "missing.mcap")


def test_a_directory_without_metadata_is_not_a_recording(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"directory without metadata\.yaml"):
        open_recording(tmp_path)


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


def test_a_sqlite_file_without_rosbag2_tables_is_rejected(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "other.db3"
    with sqlite3.connect(path) as connection:
        connection.execute("CREATE TABLE t (x INTEGER)")
    with pytest.raises(RecordingError, match="without rosbag2 tables"):
        open_recording(path)


def test_an_unknown_type_on_a_requested_topic_raises_decode_error(tmp_path: Path) -> None:
    path = tmp_path / "custom.mcap"
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2")
        schema = writer.register_schema("custom_msgs/msg/Thing", "", b"")
        channel = writer.register_channel("/thing", "cdr", schema)
        writer.add_message(channel, 1, b"\x00\x01\x00\x00abcd", 1)
        writer.finish()
    with open_recording(path) as reader:
        assert reader.topics()["/thing"].msgtype == "custom_msgs/msg/Thing"
        assert len(list(reader.raw_messages())) == 1
        with pytest.raises(DecodeError, match=r"custom\.mcap: topic /thing: cannot decode custom_msgs/msg/Thing"):
            list(reader.messages(["/thing"]))
        assert list(reader.messages()) == []
        assert any("/thing" in p and "skipped" in p for p in reader.problems)


def test_a_message_that_does_not_decode_is_skipped_counted_and_named(tmp_path: Path, sample_recordings) -> None:
    """One JointState whose bytes are cut short, one with garbage: every other message still comes back
    (before: DecodeError, and ingest lost the whole recording)."""
    from mcap_layouts import Layout, read_stream, write_layout

    stream = read_stream(sample_recordings["mcap-ros2"])
    joints = TOPICS["joint_states"][0]
    on_joints = [i for i, m in enumerate(stream.messages) if stream.topic(m) == joints]
    bad = [stream.messages[on_joints[10]], stream.messages[on_joints[40]]]
    bad[0].data = bad[0].data[:9]
    bad[1].data = b"\x00\x01\x00\x00" + b"\xff" * 12
    path = write_layout(stream, Layout(frozenset({"ch", "chx", "mx", "st", "rch", "rsh"}), "zstd"), tmp_path / "b.mcap")
    with open_recording(path) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert reader.skipped_messages == {joints: 2}
        assert reader.truncated
        lines = [p for p in reader.problems if p.startswith(f"topic {joints}: ")]
        assert len(lines) == 1
        assert lines[0].startswith(
            f"topic {joints}: 2 messages cannot be decoded as sensor_msgs/msg/JointState and were skipped (first at "
        )
        list(reader.messages([joints]))  # read again: the same two, counted once
        assert reader.skipped_messages == {joints: 2} and len(reader.problems) == len(set(reader.problems))
    expected = sorted((stream.topic(m), m.log_time) for m in stream.messages if m not in bad)
    assert sorted(got) == expected and len(got) == len(stream.messages) - 2


# -- finding recordings ------------------------------------------------------------------------------
def test_find_recordings_walks_folders_follows_symlinks_and_sorts(tmp_path: Path, sample_recordings) -> None:
    root = tmp_path / "root"
    (root / "b" / "deeper").mkdir(parents=True)
    (root / ".hidden").mkdir()
    shutil.copy(sample_recordings["mcap-ros2"], root / "b" / "deeper" / "z.mcap")
    shutil.copy(sample_recordings["ros1-bag"], root / "a.bag")
    shutil.copy(sample_recordings["ros1-bag"], root / ".hidden" / "h.bag")
    shutil.copytree(sample_recordings["rosbag2-mcap"], root / "b" / "r2")
    (root / "notes.txt").write_text("not a recording")
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.copy(sample_recordings["mcap-ros1"], outside / "linked.mcap")
    os.symlink(outside, root / "link")
    os.symlink(root, root / "b" / "loop")  # a loop must not hang or duplicate
    found = find_recordings([root])
    assert found == sorted(found)
    assert [p.relative_to(root).as_posix() for p in found] == ["a.bag", "b/deeper/z.mcap", "b/r2", "link/linked.mcap"]
    assert find_recordings([root / "b" / "r2", root / "a.bag", root / "a.bag"]) == [root / "b" / "r2", root / "a.bag"]
    assert find_recordings([root / "b" / "r2" / "metadata.yaml"]) == [root / "b" / "r2"]


def test_find_recordings_rejects_missing_paths_and_empty_folders(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="nope: not found"):
        find_recordings([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="no recordings in this directory"):
        find_recordings([tmp_path / "empty"])


def test_a_recording_path_ending_in_dot_dot_is_named_after_the_directory_it_means(
    tmp_path: Path, sample_recordings
) -> None:
    """(before: named '..', so its outputs landed beside --out instead of inside it)"""
    bag = tmp_path / "lab_bag"
    shutil.copytree(sample_recordings["rosbag2-sqlite3"], bag)
    (bag / "sub").mkdir()
    assert recording_name(bag / "sub" / "..") == "lab_bag"
    assert recording_name(f"{bag}/sub/../") == "lab_bag"
    assert recording_name(bag / ".") == "lab_bag"
    with open_recording(bag / "sub" / "..") as reader:
        assert len(list(reader.raw_messages())) > 0


def test_recording_name_is_the_file_stem_or_directory_name(tmp_path: Path, sample_recordings) -> None:
    assert recording_name(tmp_path / "lab_03.mcap") == "lab_03"
    assert recording_name("x/y/session.bag") == "session"
    assert recording_name(sample_recordings["rosbag2-mcap"]) == sample_recordings["rosbag2-mcap"].name
    assert recording_name(sample_recordings["rosbag2-mcap"] / "metadata.yaml") == sample_recordings["rosbag2-mcap"].name


# -- damage ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9])
@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_recordings_give_their_readable_prefix_and_say_what_was_lost(
    tmp_path: Path, sample_recordings, sample_events, fmt: str, fraction: float
) -> None:
    path = damaged_copy(
        sample_recordings[fmt], tmp_path / sample_recordings[fmt].name, lambda data: data[: int(len(data) * fraction)]
    )
    with open_recording(path) as reader:
        if not list(reader.raw_messages()):  # cut before its first message: an error that says so
            with pytest.raises(RecordingError, match=r": no message is readable: .*truncated or damaged at"):
                reader.topics()
            assert fraction < 0.5
            return
        counts = {name: info.count for name, info in reader.topics().items()}
        got = [(m.topic, m.log_time_ns, header_stamp_ns(m.msg)) for m in reader.messages()]
        assert reader.truncated
        assert any("truncated" in problem and "the rest is lost" in problem for problem in reader.problems)
        assert all("\n" not in problem for problem in reader.problems)
    expected = [(e.topic, e.log_time_ns, _stamp(e)) for e in sample_events]
    if fmt == "rosbag2-sqlite3":
        # the page torn by the cut loses its first-inserted rows (stored at its end) but keeps later ones
        assert in_order_within(got, expected) and got[: max(0, len(got) - 8)] == expected[: max(0, len(got) - 8)]
    else:
        assert got == expected[: len(got)]
    assert sum(counts.values()) == len(got)
    if fraction >= 0.5:
        assert len(got) >= (fraction - 0.2) * len(expected)


def _flip_middle(data: bytes) -> bytes:
    damaged = bytearray(data)
    middle = len(data) // 2
    damaged[middle : middle + 64] = bytes(b ^ 0xFF for b in damaged[middle : middle + 64])
    return bytes(damaged)


@pytest.mark.parametrize("fmt", MCAP_FORMATS)
def test_a_corrupt_mcap_chunk_is_skipped_and_reported(tmp_path: Path, sample_recordings, sample_events, fmt: str):
    path = damaged_copy(sample_recordings[fmt], tmp_path / sample_recordings[fmt].name, _flip_middle)
    with open_recording(path) as reader:
        got = [(m.topic, m.log_time_ns) for m in reader.messages()]
        assert reader.truncated
        lost = [p for p in reader.problems if "is damaged" in p]
        assert len(lost) == 1 and "messages are lost" in lost[0]
    expected = [(e.topic, e.log_time_ns) for e in sample_events]
    assert 0 < len(expected) - len(got) < len(expected) / 4
    assert set(got) <= set(expected)
    assert got == sorted(got, key=lambda item: item[1])


@pytest.mark.parametrize("fmt", ["ros1-bag", "rosbag2-sqlite3"])
def test_flipped_bytes_without_checksums_never_raise(tmp_path: Path, sample_recordings, fmt: str) -> None:
    """ROS 1 bags and sqlite3 have no checksums over message data: damage there may go unnoticed, but
    reading must not fail with a traceback."""
    path = damaged_copy(sample_recordings[fmt], tmp_path / sample_recordings[fmt].name, _flip_middle)
    with open_recording(path) as reader:
        raw = list(reader.raw_messages())
        assert raw or reader.truncated


@pytest.mark.parametrize("fmt", ["mcap-ros2", "mcap-ros1"])
def test_an_unfinished_mcap_is_read_whole_in_log_time_order(tmp_path: Path, sample_events, fmt: str) -> None:
    """An MCAP whose writer died before the summary: read sequentially, every chunk comes back."""
    path = write_recording(sample_events, tmp_path / "unfinished.mcap", fmt, unfinished=True)
    with open_recording(path) as reader:
        got = [(topic, log_time) for topic, log_time, _ in reader.raw_messages()]
        assert sum(info.count for info in reader.topics().values()) == len(sample_events)
        assert any("no intact MCAP index" in p for p in reader.problems)
    assert got == [(e.topic, e.log_time_ns) for e in sample_events]


def _mcap_chunk_count(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return len(summary.chunk_indexes)


@pytest.mark.parametrize("fmt", ["mcap-ros2", "mcap-ros1"])
def test_an_unfinished_mcap_is_counted_from_its_message_indexes(
    tmp_path: Path, sample_events, fmt: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A recorder killed before its summary still wrote each chunk's Message Index records after it: the topic
    counts come from those, decompressing only the chunks that declare a channel (before: every chunk, then
    every chunk again to read the messages). A cut inside a later chunk counts what is readable before it."""
    from pipeline.readers import _mcap

    whole = write_recording(sample_events, tmp_path / "whole.mcap", fmt)
    truth = topic_counts(whole)
    chunks = _mcap_chunk_count(whole)
    decompressed: list[int] = []
    original = _mcap._chunk_group
    monkeypatch.setattr(_mcap, "_chunk_group", lambda content: decompressed.append(1) or original(content))
    path = write_recording(sample_events, tmp_path / "unfinished.mcap", fmt, unfinished=True)
    with open_recording(path) as reader:
        topics = {name: (info.msgtype, info.count) for name, info in reader.topics().items()}
        counting = len(decompressed)
        read = messages_per_topic(reader)
        # its last record, a message index, ends in zero bytes: not a zero-filled tail (as it was reported)
        assert path.read_bytes().endswith(b"\0\0\0\0")
        assert [p for p in reader.problems if "truncated or damaged" in p] == [
            f"unfinished.mcap: truncated or damaged at byte {path.stat().st_size} of {path.stat().st_size} (the file "
            f"ends before its Data End record): read {len(sample_events)} messages up to log time "
            f"{(sample_events[-1].log_time_ns - sample_events[0].log_time_ns) / 1e9:.1f} s; the rest is lost"
        ]
    assert topics == truth and read == {name: count for name, (_, count) in truth.items()}
    # one chunk per topic at most declares a channel (sample_events registers a topic at its first message)
    assert chunks > 10 and counting <= len(truth) < chunks
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    with open_recording(cut) as reader:
        counts = {name: info.count for name, info in reader.topics().items()}
        read = messages_per_topic(reader)
        assert any("truncated or damaged" in p for p in reader.problems)
    assert {name: count for name, count in counts.items() if count} == read
    assert 0 < sum(read.values()) < len(sample_events)


def test_an_mcap_cut_between_its_last_chunks_index_records_counts_what_it_reads(tmp_path: Path, sample_events) -> None:
    """Killed while writing the Message Index records of its last chunk: that chunk is counted from its records,
    not from the part of its index that was written."""
    path = write_recording(sample_events, tmp_path / "unfinished.mcap", "mcap-ros2", unfinished=True)
    data = path.read_bytes()
    offset, last_chunk, index_ends = 8, -1, []
    while offset + 9 <= len(data):
        opcode, length = data[offset], int.from_bytes(data[offset + 1 : offset + 9], "little")
        end = offset + 9 + length
        if opcode == 0x06:
            last_chunk, index_ends = offset, []
        elif opcode == 0x07 and last_chunk >= 0:
            index_ends.append(end)
        offset = end
    assert len(index_ends) >= 2  # the last chunk holds messages of several channels
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: index_ends[0]])  # its first index record written, the others not
    with open_recording(cut) as reader:
        counts = {name: info.count for name, info in reader.topics().items()}
        read = messages_per_topic(reader)
    assert counts == read and sum(read.values()) == len(sample_events)


def test_an_mcap_without_message_indexes_is_counted_by_reading_it(tmp_path: Path, sample_events) -> None:
    """No summary and no Message Index records (a writer told to write none): counted from the chunks."""
    whole = write_recording(sample_events, tmp_path / "whole.mcap", "mcap-ros2")
    no_indexes = {"index_types": IndexType.NONE}
    path = write_recording(sample_events, tmp_path / "bare.mcap", "mcap-ros2", unfinished=True, mcap_options=no_indexes)
    assert topic_counts(path) == topic_counts(whole)


def test_an_mcap_cut_inside_its_summary_still_gives_every_message(tmp_path: Path, sample_recordings, sample_events):
    path = damaged_copy(sample_recordings["mcap-ros2"], tmp_path / "cut.mcap", lambda d: d[:-200])
    with open_recording(path) as reader:
        got = [log_time for _, log_time, _ in reader.raw_messages()]
    assert got == [e.log_time_ns for e in sample_events]


def test_reading_twice_reports_each_problem_once(tmp_path: Path, sample_recordings) -> None:
    path = damaged_copy(sample_recordings["mcap-ros2"], tmp_path / "t.mcap", lambda d: d[: len(d) // 2])
    with open_recording(path) as reader:
        list(reader.raw_messages())
        first = list(reader.problems)
        list(reader.raw_messages())
        assert reader.problems == first


def test_recording_path_helper_names_formats(tmp_path: Path) -> None:
    assert recording_path(tmp_path, "mcap-ros1").suffix == ".mcap"
    assert recording_path(tmp_path, "rosbag2-mcap").suffix == ""


# -- zero-filled tails (what power loss leaves behind a preallocated file) -------------------------------
ZERO_TAIL = 16 * 1024 * 1024


@pytest.mark.parametrize("fmt", ["mcap-ros2", "ros1-bag"])
def test_a_zero_filled_tail_is_named_and_costs_about_nothing(tmp_path: Path, sample_recordings, fmt: str) -> None:
    """16 MB of zeros after 70 % of a recording: the same messages as the file cut there, in about its time
    (before: the MCAP reader parsed the zeros as millions of empty records, 25 s for inspect; the bag
    reader kept a chunk completed by zeros), and the problem says where the zeros start."""
    import time

    from pipeline.commands.inspect import inspect_recording

    data = sample_recordings[fmt].read_bytes()
    prefix = data[: int(len(data) * 0.7)]
    clean = tmp_path / f"clean{sample_recordings[fmt].suffix}"
    clean.write_bytes(prefix)
    zeroed = tmp_path / f"zeroed{sample_recordings[fmt].suffix}"
    zeroed.write_bytes(prefix + bytes(ZERO_TAIL))
    inspect_recording(clean)  # imports and type stores built once, outside the timing

    def timed(path: Path) -> tuple[float, dict[str, Any]]:
        start = time.perf_counter()
        report = inspect_recording(path)
        return time.perf_counter() - start, report

    clean_s, clean_report = min(timed(clean), timed(clean), key=lambda r: r[0])
    zeroed_s, zeroed_report = timed(zeroed)
    print(f"{fmt}: inspect {zeroed_s:.2f} s with a 16 MB zero tail, {clean_s:.2f} s without")  # docs/recordings.md (-s)
    assert zeroed_s < 3 * clean_s + 1.0, f"{zeroed_s:.2f} s with the zero tail, {clean_s:.2f} s without"
    assert [t["count"] for t in zeroed_report["topics"]] == [t["count"] for t in clean_report["topics"]]
    assert zeroed_report["truncated"]
    start = len(prefix.rstrip(b"\0"))
    named = [p for p in zeroed_report["problems"] if f"zero-filled from byte {start} to the end" in p]
    assert len(named) == 1 and "the rest is lost" in named[0]


def test_zero_bytes_where_a_record_should_start_are_damage_not_records(tmp_path: Path, sample_recordings) -> None:
    """A zeroed block in the middle of an unfinished MCAP: opcode 0x00 is no record; what came before is kept."""
    data = bytearray(sample_recordings["mcap-ros2"].read_bytes())
    with open_recording(sample_recordings["mcap-ros2"]) as reader:
        summary = reader._sources[0]._summary
        chunk = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)[5]
    path = tmp_path / "zeroed_block.mcap"  # (its end cut off, so that no index is used)
    path.write_bytes(data[: chunk.chunk_start_offset] + bytes(4096) + data[chunk.chunk_start_offset : -1000])
    with open_recording(path) as reader:
        got = list(reader.raw_messages())
        problem = next(p for p in reader.problems if "the rest is lost" in p)
    assert f"at byte {chunk.chunk_start_offset} " in problem and "not a record (opcode 0x00)" in problem
    assert 0 < len(got) < len(_all_raw(sample_recordings["mcap-ros2"]))


def _all_raw(path: Path) -> list[tuple[str, int, bytes]]:
    with open_recording(path) as reader:
        return [(t, lt, bytes(d)) for t, lt, d in reader.raw_messages()]


# -- a bug in a reader is a bug, not a damaged recording ------------------------------------------------------------
def _bug(exception: type[Exception]):
    def helper(*args: object, **kwargs: object) -> None:
        raise exception("injected bug")

    return helper


def _without_bag_index(path: Path) -> Path:
    data = bytearray(path.read_bytes())
    marker = data.index(b"index_pos=") + len(b"index_pos=")
    data[marker : marker + 8] = bytes(8)  # the scan path: as a recorder that was killed leaves it
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize(
    ("fmt", "indexed", "module", "helper", "exception"),
    [
        ("mcap-ros2", True, "pipeline.readers._mcap_chunks", "_messages", KeyError),
        ("mcap-ros2", False, "pipeline.readers._mcap", "chunk_records", TypeError),
        ("ros1-bag", True, "pipeline.readers._ros1bag", "_read_chunk", IndexError),
        ("ros1-bag", False, "pipeline.readers._ros1bag", "_records", KeyError),
    ],
    ids=["mcap-indexed", "mcap-sequential", "bag-indexed", "bag-scanned"],
)
def test_a_bug_in_a_reader_exits_1_as_an_internal_error_not_as_damage(
    tmp_path: Path, sample_events, capsys, monkeypatch, fmt, indexed, module, helper, exception
) -> None:
    """The readers catch broadly only around the libraries' calls on the file's bytes: an exception of armpipe's
    own code while reading (here injected into a chunk-loading helper) reaches the CLI as what it is."""
    import importlib

    from pipeline import cli

    path = write_recording(sample_events, recording_path(tmp_path, fmt), fmt, unfinished=not indexed)
    if fmt == "ros1-bag" and not indexed:
        _without_bag_index(path)
    before = path.read_bytes()
    monkeypatch.setattr(importlib.import_module(module), helper, _bug(exception))
    with pytest.raises(SystemExit) as done:
        cli.main(["inspect", "--json", str(path)])
    out, err = capsys.readouterr()
    assert done.value.code == 1 and out == ""
    assert err.strip().splitlines() == [
        f"armpipe: internal error: {exception.__name__}: {exception('injected bug')!s} "
        "(set ARMPIPE_DEBUG=1 for a traceback)"
    ]
    assert path.read_bytes() == before
