"""Every MCAP layout the spec allows reads fully: all messages raw and decoded, and ``inspect`` agrees.

The layouts are the MCAP conformance suite's feature combinations (``mcap_layouts``) written over real
streams: all 1650 over the ROS 2 talker recorded by ROS 2's own recorder (../shared/fixtures), a sample of
them over the test suite's multi-topic camera stream. Before the reader took missing channels and schemas
from the data section and bounded records by their length, 954 of the 1650 talker layouts failed: 762 read
no message at all (no repeated channels, or padded records inside chunks) and 192 decoded none (no
repeated schemas). Padded only outside chunks, as the conformance suite pads, 576 failed (384 + 192, the
figures of issue 10).
"""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap_layouts import Layout, Stream, layouts, read_stream, write_layout

from pipeline.commands import inspect as inspect_module
from pipeline.commands.inspect import inspect_recording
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
