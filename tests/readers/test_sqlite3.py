"""pipeline.readers._sqlite3: a rosbag2 sqlite3 storage file that is cut is salvaged from its surviving pages in
log-time order; a file that is not SQLite, or is cut in its header, says which."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from recording_damage import damaged_copy, in_order_within
from recording_writers import TOPICS, storage_file, write_recording

from pipeline.errors import RecordingError
from pipeline.readers import open_recording


def _cut_db3(recording: Path, target: Path, fraction: float) -> Path:
    return damaged_copy(recording, target, lambda data: data[: int(len(data) * fraction)])


@pytest.mark.parametrize("fraction", [0.1, 0.5])
def test_a_truncated_sqlite3_bag_is_salvaged_in_rowid_order_not_through_its_lost_index(
    tmp_path: Path, sample_recordings, sample_events, fraction: float
) -> None:
    """Rows of the surviving pages are read whatever became of timestamp_idx, and counted in topics()."""
    path = _cut_db3(sample_recordings["rosbag2-sqlite3"], tmp_path / "cut", fraction)
    with open_recording(path) as reader:
        got = [(topic, log_time) for topic, log_time, _ in reader.raw_messages()]
        if not got:  # no surviving row: an error that says so
            with pytest.raises(RecordingError, match="no message is readable"):
                reader.topics()
            return
        counts = {name: info.count for name, info in reader.topics().items()}
    expected = [(e.topic, e.log_time_ns) for e in sample_events]
    assert len(got) >= (fraction - 0.1) * len(sample_events)
    assert in_order_within(got, expected) and got[: max(0, len(got) - 8)] == expected[: max(0, len(got) - 8)]
    assert counts == {name: sum(topic == name for topic, _ in got) for name in counts}


def test_a_truncated_sqlite3_bag_reports_one_cut_whatever_topics_are_read(tmp_path: Path, sample_recordings) -> None:
    path = _cut_db3(sample_recordings["rosbag2-sqlite3"], tmp_path / "cut", 0.9)
    with open_recording(path) as reader:
        reader.topics()
        list(reader.raw_messages([TOPICS["joint_states"][0]]))
        list(reader.raw_messages([TOPICS["color"][0], TOPICS["depth"][0]]))
        cuts = [p for p in reader.problems if "truncated" in p and "the rest is lost" in p]
    assert len(cuts) == 1, reader.problems


def test_salvaged_sqlite3_rows_inserted_out_of_order_come_back_in_log_time_order(tmp_path: Path, sample_events) -> None:
    shuffled = list(sample_events)
    for i in range(0, len(shuffled) - 1, 2):  # each pair inserted late-first
        shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    folder = write_recording(shuffled, tmp_path / "rec", "rosbag2-sqlite3")
    path = _cut_db3(folder, tmp_path / "cut", 0.6)
    with open_recording(path) as reader:
        got = [log_time for _, log_time, _ in reader.raw_messages()]
        assert reader.truncated
    assert len(got) > len(sample_events) // 3
    assert got == sorted(got)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (bytes(np.random.default_rng(3).integers(0, 256, 8192, dtype=np.uint8)), r"not an SQLite database"),
        (b"SQLite format 3\x00" + b"\x10\x00", r"sqlite3 database truncated inside its header \(18 bytes\)"),
        (b"SQLite fo", r"sqlite3 database truncated inside its header"),
    ],
)
def test_a_storage_file_that_is_not_sqlite_or_cut_in_its_header_says_which(
    tmp_path: Path, sample_recordings, content: bytes, match: str
) -> None:
    folder = shutil.copytree(sample_recordings["rosbag2-sqlite3"], tmp_path / "rec")
    storage_file(folder).write_bytes(content)
    with pytest.raises(RecordingError, match=match) as info:
        open_recording(folder)
    assert "\n" not in str(info.value) and str(storage_file(folder)) in str(info.value)
