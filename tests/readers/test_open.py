"""pipeline.readers (open_recording, find_recordings): every format reads back the same stream; bad inputs give
one-line RecordingErrors; damaged files give their readable part and say what was lost. Each format's own
cases are in test_mcap.py, test_ros1bag.py, test_rosbag2.py and test_sqlite3.py."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from recording_damage import damaged_copy, in_order_within
from recording_writers import (
    FORMATS,
    MESSAGE_JOINT_ORDER,
    TOPICS,
    Builder,
    Event,
    recording_path,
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
    with pytest.raises(RecordingError, match=r"directory without metadata\.yaml") as info:
        open_recording(tmp_path)
    # what a user can do, in the command line's words (not an internal function's name)
    assert "a folder of recordings is for `armpipe run`; name one recording in it" in str(info.value)
    assert "find_recordings" not in str(info.value)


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


def test_hidden_files_in_a_folder_are_skipped_as_hidden_folders_are(tmp_path: Path, sample_recordings) -> None:
    """What find_recordings' docstring says (hidden entries skipped), for files as well: the ``._a.mcap``
    AppleDouble file macOS writes beside each copied file is not a recording that fails the batch."""
    root = tmp_path / "root"
    root.mkdir()
    shutil.copy(sample_recordings["mcap-ros2"], root / "a.mcap")
    (root / "._a.mcap").write_bytes(b"\x00\x05\x16\x07" + bytes(4092))  # an AppleDouble header
    shutil.copy(sample_recordings["ros1-bag"], root / ".partial.bag")
    assert find_recordings([root]) == [root / "a.mcap"]
    assert find_recordings([root / ".partial.bag"]) == [root / ".partial.bag"]  # named explicitly: itself


def test_a_folders_dangling_link_or_fifo_named_as_a_recording_is_listed_and_refused_with_its_reason(
    tmp_path: Path, sample_recordings
) -> None:
    """A .mcap link whose target is gone (an unmounted share) or a FIFO is one of the folder's recordings that
    fails, with its reason, not one silently left out of the batch."""
    root = tmp_path / "root"
    root.mkdir()
    shutil.copy(sample_recordings["mcap-ros2"], root / "good.mcap")
    os.symlink(tmp_path / "unmounted" / "gone.mcap", root / "gone.mcap")
    os.mkfifo(root / "pipe.bag")
    found = find_recordings([root])
    assert [p.name for p in found] == ["gone.mcap", "good.mcap", "pipe.bag"]
    with pytest.raises(RecordingError) as gone:
        open_recording(root / "gone.mcap")
    target = tmp_path / "unmounted" / "gone.mcap"
    assert str(gone.value) == f"{root / 'gone.mcap'}: not found (a symbolic link to {target}, which does not exist)"
    with pytest.raises(RecordingError, match=r"pipe\.bag: not a regular file"):
        open_recording(root / "pipe.bag")
    with pytest.raises(RecordingError, match=r"gone\.mcap: not found \(a symbolic link to .*gone\.mcap, which does"):
        find_recordings([root / "gone.mcap"])  # named on the command line: the same reason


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


def test_a_symlink_to_a_listed_recording_is_read_once_and_said(tmp_path: Path, sample_recordings, caplog) -> None:
    """Two names for one file (a symlink beside its target) are one recording; the second name is not dropped
    silently."""
    root = tmp_path / "root"
    root.mkdir()
    shutil.copy(sample_recordings["mcap-ros2"], root / "a.mcap")
    os.symlink(root / "a.mcap", root / "b.mcap")
    with caplog.at_level(logging.WARNING, logger="pipeline.readers._open"):
        assert find_recordings([root]) == [root / "a.mcap"]
    assert [r.getMessage() for r in caplog.records] == [
        f"{root / 'b.mcap'}: the same recording as {root / 'a.mcap'}, read once"
    ]
