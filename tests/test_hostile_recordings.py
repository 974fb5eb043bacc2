"""Reader-level hostile inputs (issue 25): files whose own records contradict each other or hold what no recorder
writes. Each must give a problem line that says what is wrong, read what is true, and leave the file untouched;
none may change a result without a word.

One clean session is written as MCAP and as a ROS 1 bag, and each hostile file is made from it: log times past
2^63 ns on 15 joint messages, a Statistics record claiming ten times the counts, a chunk index that moves one
chunk's start 0.4 s later, a Channel record redefining the joints' channel id (read through the summary and
sequentially), and a ROS 1 connection record in the bag's index that gives the joints' connection id to the color
topic. Files are written by the bad-input corpus' and the MCAP layouts' own writers (mcap's and rosbags' record
serialisers), never by armpipe's readers. One ``armpipe run`` reads them all; ``inspect`` runs in this process.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import mcap_layouts
import pandas as pd
import pytest
from bad_corpus import JOINT_STATES, hash_tree, render_session, write_session
from mcap.records import Channel, Message
from rosbags.rosbag1 import Reader as Bag1Reader

from pipeline import cli
from pipeline.simulate import SimConfig
from pipeline.simulate.messages import Record

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "params.yaml"
RUN_OPTIONS = ["--params", str(PARAMS), "--skip-train", "--no-progress"]
SESSION = SimConfig(duration_s=1.5, seed=1, width=160, height=120)  # 45 color frames, 103 joint states
COLOR = "/camera/color/image_raw"
FAR_MESSAGES = 15
FULL = mcap_layouts.Layout(frozenset({"ch", "mx", "st", "rsh", "rch", "chx", "sum"}), "zstd")  # as a recorder
SEQUENTIAL = mcap_layouts.Layout(frozenset({"ch", "mx", "st", "rsh", "rch"}), "zstd")  # no chunk index
CHUNK_BYTES = 64 * 1024
LYING_CHUNK = 3  # the chunk whose index entry claims a start 0.4 s late
LATE_NS = 400_000_000


@dataclass(frozen=True)
class Hostile:
    folder: Path
    hashes: dict[str, str]
    run_code: int
    run_stderr: str
    summary: dict
    samples: pd.DataFrame


def _far_log_times(topic: str, log_ns: int, record: Record, i: int) -> Iterable[tuple[str, int, Record]]:
    """15 joint messages logged at 2^63 ns and later (MCAP's field is u64: it can hold them)."""
    if topic == JOINT_STATES and i % 5 == 2 and i < 5 * FAR_MESSAGES:
        return [(topic, (1 << 63) + i, record)]
    return [(topic, log_ns, record)]


def _mcap_variants(clean: Path, folder: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    stream = mcap_layouts.read_stream(clean)
    joints = next(c for c in stream.channels.values() if c.topic == JOINT_STATES)
    image = next(c for c in stream.channels.values() if c.topic == COLOR)
    mcap_layouts.write_layout(stream, FULL, folder / "clean_layout.mcap", chunk_bytes=CHUNK_BYTES)

    statistics = mcap_layouts.Statistics
    with monkeypatch.context() as mp:

        def inflated(**fields):
            fields["channel_message_counts"] = {k: 10 * n for k, n in fields["channel_message_counts"].items()}
            return statistics(**{**fields, "message_count": 10 * fields["message_count"]})

        mp.setattr(mcap_layouts, "Statistics", inflated)
        mcap_layouts.write_layout(stream, FULL, folder / "statistics_10x.mcap", chunk_bytes=CHUNK_BYTES)

    chunk_index = mcap_layouts.ChunkIndex
    written = []
    with monkeypatch.context() as mp:

        def lying(**fields):
            written.append(fields["chunk_start_offset"])
            if len(written) == LYING_CHUNK + 1:
                fields["message_start_time"] += LATE_NS
            return chunk_index(**fields)

        mp.setattr(mcap_layouts, "ChunkIndex", lying)
        mcap_layouts.write_layout(stream, FULL, folder / "lying_chunk_index.mcap", chunk_bytes=CHUNK_BYTES)

    add = mcap_layouts._File.add
    redefinition = Channel(
        id=joints.id,
        schema_id=image.schema_id,
        topic=JOINT_STATES,
        message_encoding=image.message_encoding,
        metadata={},
    )
    for layout, name in ((FULL, "channel_redefined.mcap"), (SEQUENTIAL, "channel_redefined_sequential.mcap")):
        seen = [0]
        with monkeypatch.context() as mp:

            def add_redefining(self, record, seen=seen):
                if isinstance(record, Message):
                    seen[0] += 1
                    if seen[0] == len(stream.messages) // 3:  # a third of the way in: inside a chunk
                        add(self, redefinition)
                add(self, record)

            mp.setattr(mcap_layouts._File, "add", add_redefining)
            mcap_layouts.write_layout(stream, layout, folder / name, chunk_bytes=CHUNK_BYTES)


def _conflicting_bag(clean: Path, out: Path) -> None:
    """The bag's index section (after every chunk) describes the color topic's connection with the joints' id."""
    with Bag1Reader(clean) as reader:
        ids = {c.topic: c.id for c in reader.connections}
    data = bytearray(clean.read_bytes())
    topic_at = data.rindex(f"topic={COLOR}".encode())  # the last: the index section's connection record
    conn_at = data.rindex(b"conn=" + ids[COLOR].to_bytes(4, "little"), 0, topic_at)
    assert topic_at - conn_at < 100, "conn= and topic= of one record header"
    data[conn_at + 5 : conn_at + 9] = ids[JOINT_STATES].to_bytes(4, "little")
    out.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> Hostile:
    folder = tmp_path_factory.mktemp("hostile")
    session = render_session(SESSION)
    scratch = tmp_path_factory.mktemp("hostile_sources")
    write_session(session, scratch / "clean.mcap", "mcap")
    write_session(session, folder / "clean_bag.bag", "bag")
    write_session(session, folder / "far_log_times.mcap", "mcap", _far_log_times)
    with pytest.MonkeyPatch.context() as mp:
        _mcap_variants(scratch / "clean.mcap", folder, mp)
    _conflicting_bag(folder / "clean_bag.bag", folder / "conflicting_connection.bag")
    hashes = hash_tree(folder)
    out = tmp_path_factory.mktemp("hostile_run") / "out"
    res = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "run", str(folder), *RUN_OPTIONS, "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    summary = json.loads((out / "qa" / "summary.json").read_text())
    return Hostile(folder, hashes, res.returncode, res.stderr, summary, pd.read_parquet(out / "samples.parquet"))


def _inspect(capsys: pytest.CaptureFixture[str], path: Path) -> dict:
    with pytest.raises(SystemExit) as done:
        cli.main(["inspect", "--json", "--params", str(PARAMS), str(path)])
    out, err = capsys.readouterr()
    assert done.value.code == 0 and err == "", err
    return json.loads(out)


def _problems(report: dict, pattern: str) -> list[str]:
    return [p for p in report["problems"] if re.search(pattern, p)]


def _rows(hostile: Hostile, stem: str) -> pd.DataFrame:
    """The recording's rows less what is named after the recording (its trajectory ids, hence its split)."""
    rows = hostile.samples[hostile.samples["recording"] == stem]
    return rows.drop(columns=["recording", "trajectory_id", "split"]).reset_index(drop=True)


def _counts(report: dict) -> dict[str, int]:
    return {topic["name"]: topic["count"] for topic in report["topics"]}


def _inventory_counts(hostile: Hostile, stem: str) -> dict[str, int]:
    topics = hostile.summary["recordings"][stem]["inventory"]["topics"]
    return {topic["name"]: topic["count"] for topic in topics}


def test_the_batch_reads_every_hostile_file_and_leaves_them_untouched(hostile: Hostile) -> None:
    """One line for the one recording with nothing left to read (the bag whose color connection is gone, see
    below), the rest processed; no traceback; no input changed."""
    assert hash_tree(hostile.folder) == hostile.hashes
    assert "Traceback" not in hostile.run_stderr
    failed = {stem for stem, rec in hostile.summary["recordings"].items() if rec.get("error")}
    assert failed == {"conflicting_connection"}, hostile.run_stderr
    assert hostile.run_code == 3, hostile.run_stderr  # some recordings failed, others gave rows
    skipped = [line for line in hostile.run_stderr.splitlines() if "conflicting_connection" in line]
    assert skipped == [
        f"armpipe: skipped {hostile.folder / 'conflicting_connection.bag'}: missing configured topic {COLOR} (color)"
    ]


def test_log_times_past_2_63_ns_are_skipped_per_message_and_the_rest_is_read(hostile: Hostile, capsys) -> None:
    report = _inspect(capsys, hostile.folder / "far_log_times.mcap")
    line = f"topic {JOINT_STATES}: {FAR_MESSAGES} messages have a log time at or past 2\\^63 ns"
    assert len(_problems(report, line)) == 1, report["problems"]
    assert _problems(report, rf"\(first {(1 << 63) + 2} ns\)"), report["problems"]  # the first one, by log time
    clean = _inspect(capsys, hostile.folder / "clean_layout.mcap")
    expected = _counts(clean)
    expected[JOINT_STATES] -= FAR_MESSAGES
    assert _counts(report) == expected
    assert report["truncated"] is True
    # run: every color frame still gets its row; only the frames whose joints went are affected
    rows, clean_rows = _rows(hostile, "far_log_times"), _rows(hostile, "clean_layout")
    assert len(rows) == len(clean_rows) == 45
    assert (rows["stamp_ns"] == clean_rows["stamp_ns"]).all()
    assert (rows["status"] != clean_rows["status"]).sum() <= FAR_MESSAGES
    assert any(re.search(line, p) for p in hostile.summary["recordings"]["far_log_times"]["problems"])


def test_a_statistics_record_claiming_ten_times_the_counts_is_not_believed(hostile: Hostile, capsys) -> None:
    report = _inspect(capsys, hostile.folder / "statistics_10x.mcap")
    clean = _inspect(capsys, hostile.folder / "clean_layout.mcap")
    assert _problems(report, rf"Statistics record's message counts .*{JOINT_STATES} 1030 -> 103"), report["problems"]
    assert _counts(report) == _counts(clean)
    assert _inventory_counts(hostile, "statistics_10x") == _inventory_counts(hostile, "clean_layout")
    pd.testing.assert_frame_equal(_rows(hostile, "statistics_10x"), _rows(hostile, "clean_layout"))


def test_a_chunk_index_that_lies_about_a_chunks_start_is_said_and_the_chunks_own_times_used(
    hostile: Hostile, capsys
) -> None:
    """Before: the chunk was merged 0.4 s late, its frames' depth moved to depth_invalid and the only word was
    "header stamps go backwards"."""
    report = _inspect(capsys, hostile.folder / "lying_chunk_index.mcap")
    assert _problems(report, r"chunk index gives 1 chunks log times that are not their own"), report["problems"]
    assert not _problems(report, "goes backwards"), report["problems"]
    clean = _inspect(capsys, hostile.folder / "clean_layout.mcap")
    assert report["topics"] == clean["topics"]
    pd.testing.assert_frame_equal(_rows(hostile, "lying_chunk_index"), _rows(hostile, "clean_layout"))


@pytest.mark.parametrize("stem", ["channel_redefined", "channel_redefined_sequential"])
def test_a_channel_id_redefined_in_the_data_is_said_and_read_as_first_defined(
    hostile: Hostile, capsys, stem: str
) -> None:
    report = _inspect(capsys, hostile.folder / f"{stem}.mcap")
    redefined = _problems(report, rf"channel id \d+ is defined twice, as {JOINT_STATES} .* and as {JOINT_STATES} ")
    assert len(redefined) == 1 and redefined[0].endswith("its messages are read as the first"), report["problems"]
    clean = _inspect(capsys, hostile.folder / "clean_layout.mcap")
    assert _counts(report) == _counts(clean)
    pd.testing.assert_frame_equal(_rows(hostile, stem), _rows(hostile, "clean_layout"))


def test_a_conflicting_ros1_connection_record_is_said_not_read_as_images(hostile: Hostile, capsys) -> None:
    """Before: the joints' 103 messages were read (twice) as the color topic's images, 206 "cannot be decoded",
    and the joint topic had none."""
    report = _inspect(capsys, hostile.folder / "conflicting_connection.bag")
    clean = _inspect(capsys, hostile.folder / "clean_bag.bag")
    twice = _problems(
        report,
        rf"connection \d+ is described twice, as {JOINT_STATES} \(sensor_msgs/msg/JointState\) and as {COLOR} "
        r"\(sensor_msgs/msg/Image\): its messages are read as the first",
    )
    assert len(twice) == 1, report["problems"]
    assert _problems(report, r"45 messages on connection \d+ cannot be read: no connection record"), report["problems"]
    assert report["truncated"] is True
    expected = _counts(clean)
    del expected[COLOR]  # its connection is gone from the index: its messages are lost, and said
    assert _counts(report) == expected
    assert not _problems(report, "cannot be decoded"), report["problems"]
