"""Every MCAP layout the spec allows reads fully: all messages raw and decoded, and ``inspect`` agrees.

The layouts are the MCAP conformance suite's feature combinations (``mcap_layouts``) written over real
streams: all 1650 over the ROS 2 talker recorded by ROS 2's own recorder (../shared/fixtures), a sample of
them over the test suite's multi-topic camera stream. Before the reader took missing channels and schemas
from the data section and bounded records by their length, 954 of the 1650 talker layouts failed: 762 read
no message at all (no repeated channels, or padded records inside chunks) and 192 decoded none (no
repeated schemas). Padded only outside chunks, as the conformance suite pads, 576 failed (384 + 192, the
figures of issue 10).

Below them, pipeline.readers._mcap's index handling: counts from whatever index there is, files without a
profile, unfinished (no summary) and cut files.
"""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
from mcap_layouts import Layout, Stream, layouts, read_stream, write_layout
from recording_damage import damaged_copy, messages_per_topic, topic_counts
from recording_writers import TOPICS, Builder, write_recording

from pipeline.commands import inspect as inspect_module
from pipeline.commands.inspect import inspect_recording
from pipeline.errors import RecordingError
from pipeline.readers import open_recording

# Layouts that each broke a reader once: no channel or schema in the summary, padding inside chunks.
HARD = [
    Layout(frozenset({"ch", "chx"}), "zstd"),
    Layout(frozenset({"ch", "chx", "mx", "st"}), "lz4"),
    Layout(frozenset({"ch", "chx", "rch"}), ""),
    Layout(frozenset({"ch", "chx", "rsh", "st", "sum"}), "zstd"),
    Layout(frozenset({"ch", "pad"}), "lz4"),
    Layout(frozenset({"ch", "chx", "mx", "pad", "rch", "rsh", "st", "sum", "ax", "mdx"}), "zstd"),
]
SAMPLED = 40  # layouts of the camera stream besides HARD


def _plain(value: Any) -> Any:
    """A decoded message as nested tuples (rosbags' dataclasses hold numpy arrays, which do not compare)."""
    if dataclasses.is_dataclass(value):
        return tuple(_plain(getattr(value, f.name)) for f in dataclasses.fields(value))
    if isinstance(value, np.ndarray):
        return (value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (list, tuple)):
        return tuple(_plain(v) for v in value)
    return value


@dataclasses.dataclass(frozen=True)
class Truth:
    raw: list[tuple[str, int, bytes]]  # sorted
    decoded: list[tuple[str, int, Any]]
    topics: dict[str, tuple[str, int]]  # name -> (type, count)
    inspect_topics: list[dict[str, Any]]
    inspect_problems: list[str]


def _truth(original: Path, stream: Stream) -> Truth:
    raw = sorted((stream.topic(m), m.log_time, bytes(m.data)) for m in stream.messages)
    with open_recording(original) as rec:
        decoded = sorted(((m.topic, m.log_time_ns, _plain(m.msg)) for m in rec.messages()), key=lambda d: d[:2])
        topics = {name: (info.msgtype, info.count) for name, info in rec.topics().items()}
        assert not rec.problems
    assert len(decoded) == len(raw) > 0
    report = inspect_recording(original)
    return Truth(raw, decoded, topics, report["topics"], report["problems"])


def _differences(path: Path, truth: Truth) -> list[str]:
    """What reading ``path`` gets wrong, as short phrases (empty: it reads like the original)."""
    wrong = []
    with open_recording(path) as rec:
        topics = {name: (info.msgtype, info.count) for name, info in rec.topics().items()}
        raw = list(rec.raw_messages())
        if [t for _, t, _ in raw] != sorted(t for _, t, _ in raw):
            wrong.append("raw not in log-time order")
        raw_plain = sorted((topic, log_time, bytes(data)) for topic, log_time, data in raw)
        decoded = sorted(((m.topic, m.log_time_ns, _plain(m.msg)) for m in rec.messages()), key=lambda d: d[:2])
        problems = list(rec.problems)
    if topics != truth.topics:
        wrong.append(f"topics {topics}")
    if raw_plain != truth.raw:
        wrong.append(f"{len(raw_plain)} of {len(truth.raw)} raw messages")
    if decoded != truth.decoded:
        wrong.append(f"{len(decoded)} of {len(truth.decoded)} decoded messages")
    if problems:
        wrong.append(f"problems {problems}")
    report = inspect_recording(path)
    if report["topics"] != truth.inspect_topics:
        wrong.append("inspect's topics differ")
    if report["problems"] != truth.inspect_problems or report["truncated"]:
        wrong.append(f"inspect's problems {report['problems']}")
    return wrong


def _check_all(stream: Stream, truth: Truth, chosen: list[Layout], folder: Path, chunk_bytes: int) -> None:
    failures = []
    for layout in chosen:
        path = write_layout(stream, layout, folder / f"{layout.name}.mcap", chunk_bytes=chunk_bytes)
        wrong = _differences(path, truth)
        if wrong:
            failures.append(f"{layout.name}: {'; '.join(wrong)}")
        path.unlink()
    assert not failures, f"{len(failures)} of {len(chosen)} layouts misread, e.g. " + " | ".join(failures[:5])


@pytest.fixture(autouse=True)
def _robot_loaded_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """inspect loads the robot file for each recording (a YAML parse, most of its time on a 13 kB file);
    it is the same file every time and not what these layouts test."""
    joint_names = inspect_module._robot_joint_names(
        inspect_module.params_from_dict({}, base_dir=inspect_module.PROJECT_ROOT)
    )
    monkeypatch.setattr(inspect_module, "_robot_joint_names", lambda params: joint_names)


@pytest.fixture(scope="module")
def talker(shared_dir: Path) -> tuple[Stream, Truth]:
    original = shared_dir / "fixtures" / "rosbag2" / "mcap_talker" / "talker.mcap"
    if not original.is_file():
        pytest.skip(f"{original} is absent")
    stream = read_stream(original)
    return stream, _truth(original, stream)


def test_the_generator_covers_the_conformance_suites_feature_combinations() -> None:
    all_layouts = layouts()
    assert len(all_layouts) == len(set(all_layouts)) == 1650
    chunked = [layout for layout in all_layouts if layout.has("ch")]
    assert len(chunked) == 3 * 508 and {layout.compression for layout in chunked} == {"", "lz4", "zstd"}
    assert not any(layout.has("mx") or layout.has("chx") for layout in all_layouts if not layout.has("ch"))
    assert set(HARD) <= set(all_layouts)


def test_layouts_write_what_their_features_say(tmp_path: Path, talker: tuple[Stream, Truth]) -> None:
    """The generator itself: mcap's own reader sees the records each feature adds, and nothing else."""
    from mcap.reader import make_reader

    stream, _ = talker
    full = write_layout(stream, HARD[-1], tmp_path / "full.mcap", chunk_bytes=300)
    with full.open("rb") as handle:
        summary = make_reader(handle).get_summary()
        assert summary is not None
        assert len(summary.chunk_indexes) > 3 and all(ci.message_index_offsets for ci in summary.chunk_indexes)
        assert set(summary.channels) == set(stream.channels) and set(summary.schemas) == set(stream.schemas)
        assert summary.statistics is not None and summary.statistics.message_count == len(stream.messages)
        assert len(summary.attachment_indexes) == len(summary.metadata_indexes) == 1
    bare = write_layout(stream, HARD[0], tmp_path / "bare.mcap", chunk_bytes=300)
    with bare.open("rb") as handle:
        summary = make_reader(handle).get_summary()
        assert summary is not None and summary.chunk_indexes
        assert not summary.channels and not summary.schemas and summary.statistics is None
        assert not any(ci.message_index_offsets for ci in summary.chunk_indexes)
    padded = tmp_path / "padded.mcap"
    write_layout(stream, Layout(frozenset({"pad"})), padded)
    assert padded.read_bytes().count(b"\x01\xff\xff") >= len(stream.channels) + len(stream.schemas)


def test_every_layout_of_the_talker_reads_fully(tmp_path: Path, talker: tuple[Stream, Truth]) -> None:
    stream, truth = talker
    _check_all(stream, truth, layouts(), tmp_path, chunk_bytes=300)  # ~5 chunks of its 20 messages


def test_sampled_layouts_of_a_camera_stream_read_fully(tmp_path: Path, sample_recordings) -> None:
    """Seven topics (joint states at 100 Hz, images, camera info, /tf_static), about 25 chunks."""
    original = sample_recordings["mcap-ros2"]
    stream = read_stream(original)
    truth = _truth(original, stream)
    others = [layout for layout in layouts() if layout not in HARD]
    chosen = HARD + random.Random(0).sample(others, SAMPLED)
    _check_all(stream, truth, chosen, tmp_path, chunk_bytes=8 * 1024)


# -- indexes, profiles, unfinished and cut files (moved from test_open.py) --------------------------------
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
