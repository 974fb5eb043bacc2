"""pipeline.io.summary: qa/summary.json's typed records agree with schemas/summary.yaml, round-trip a real run's
file to the same bytes, build a failed recording's entry, and refuse a file of another version in one line."""

from __future__ import annotations

import dataclasses
import json

import pandas as pd
import pytest
from frames import pandas_of

from pipeline.errors import DataError
from pipeline.io.atomic import write_json_atomic
from pipeline.io.summary import (
    FAILED_KEYS,
    RECORDS,
    SUMMARY_VERSION,
    BatchSummary,
    RecordingSummary,
    failed_summary,
    read_recording_summaries,
    read_summary,
    stamp_problems,
    status_counts,
    write_recording_summaries,
    write_summary,
)
from pipeline.io.tables import STATUSES
from pipeline.resources import schema_text
from pipeline.run.recording import process_recording
from pipeline.yamlfile import load_yaml_text


def test_records_and_schema_file_name_the_same_fields_and_types():
    schema = load_yaml_text(schema_text("summary"))
    assert schema["version"] == SUMMARY_VERSION
    assert set(schema["records"]) == {cls.__name__ for cls in RECORDS}
    for cls in RECORDS:
        declared = [(f["name"], f["type"]) for f in schema["records"][cls.__name__]["fields"]]
        actual = [(f.name, f.type.removesuffix(" | None")) for f in dataclasses.fields(cls)]
        assert declared == actual, cls.__name__


def test_a_recordings_entry_counts_what_its_samples_hold(small_session, repo_params):
    result = pandas_of(process_recording(small_session, repo_params, repo_params.load_robot()))
    entry = result.summary
    assert isinstance(entry, RecordingSummary) and entry.ok is True and entry.error is None
    assert entry.counts == {s: int((result.samples["status"] == s).sum()) for s in STATUSES}
    assert entry.frames == len(result.samples)
    assert entry.camera.source == "tf_static" and len(entry.camera.optical2world) == 4
    assert entry.rmse_mm.n == int(result.samples["rmse"].notna().sum())
    again = RecordingSummary.from_dict(json.loads(json.dumps(entry.to_dict())))
    assert again == entry and "calibration_applied" not in entry.to_dict()


def test_a_failed_recordings_entry_holds_only_its_reason():
    entry = failed_summary("recordings/broken.bag", "recordings/broken.bag: Bag index looks damaged")
    data = entry.to_dict()
    assert tuple(data) == FAILED_KEYS
    assert data == {
        "path": "recordings/broken.bag",
        "ok": False,
        "error": "recordings/broken.bag: Bag index looks damaged",
        "frames": 0,
        "counts": dict.fromkeys(STATUSES, 0),
        "problems": ["recordings/broken.bag: Bag index looks damaged"],
    }
    assert RecordingSummary.from_dict(data) == entry  # the keys a read entry has are not required of it


def test_a_run_summary_file_reads_back_to_the_same_bytes(tmp_path, small_session, repo_params):
    from pipeline.run.chain import run_batch

    out = tmp_path / "run"
    run_batch([small_session], repo_params, out, skip_train=True)
    path = out / "qa" / "summary.json"
    summary = read_summary(path)
    assert isinstance(summary, BatchSummary) and summary.totals.frames > 0
    assert summary.recording(small_session.stem).ok is True
    write_summary(tmp_path / "again.json", summary)
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()
    assert json.loads(path.read_text())["summary_version"] == SUMMARY_VERSION


def test_the_gate_stages_entries_round_trip_a_failed_one_included(tmp_path):
    entries = {"b": failed_summary("b.bag", "b.bag: truncated"), "a": failed_summary("a.mcap", "a.mcap: empty")}
    write_recording_summaries(tmp_path / "gate_summary.json", entries)
    assert read_recording_summaries(tmp_path / "gate_summary.json") == entries


@pytest.mark.parametrize(
    ("version", "said"),
    [(None, "no summary_version"), (0, "summary_version 0"), (99, "summary_version 99"), ("1", "summary_version '1'")],
)
def test_a_summary_of_another_version_is_one_line_naming_the_file(tmp_path, version, said):
    path = tmp_path / "summary.json"
    body = {"recordings": {}} if version is None else {"summary_version": version, "recordings": {}}
    write_json_atomic(path, body)
    for read in (read_summary, read_recording_summaries):
        with pytest.raises(DataError, match=f"{path}.*{said}.*reads summary_version {SUMMARY_VERSION}") as err:
            read(path)
        assert "\n" not in str(err.value)


def test_a_summary_missing_keys_says_which(tmp_path):
    path = tmp_path / "summary.json"
    top = dict.fromkeys(["armpipe_version", "params", "split_balance", "metrics", "problems"])
    top["totals"] = {"recordings": 1, "failed": 0, "frames": 0, "counts": {}, "accepted_fraction": 0.0}
    body = {**top, "summary_version": SUMMARY_VERSION, "recordings": {"a": {"ok": True, "path": "a"}}}
    write_json_atomic(path, body)
    with pytest.raises(DataError, match=r"summary.json.*recordings\.a lacks error, frames, counts, problems, format"):
        read_summary(path)


def test_stamp_problems_name_the_topic_and_what_was_done():
    figures = {"duplicate_stamps": {"color": 2, "joint_states": 0}, "zero_stamps": {"depth": 1, "joint_states": 3}}
    lines = stamp_problems(figures, {"color": "/cam", "depth": "/depth", "joint_states": "/joints"})
    assert lines == [
        "topic /cam (color): 2 duplicate header stamps (each frame keeps its row)",
        "topic /depth (depth): 1 zero header stamps (they pair only with color frames stamped zero, which cannot "
        "be synced)",
        "topic /joints (joint_states): 3 zero header stamps (those samples are skipped)",
    ]


def test_status_counts_list_every_status_in_the_contracts_order_and_nothing_else():
    column = pd.Series(["accepted", "led_not_found", None, "accepted", "not_a_status"], dtype="str")
    counts = status_counts(column)
    assert list(counts) == list(STATUSES)
    assert counts == {**dict.fromkeys(STATUSES, 0), "accepted": 2, "led_not_found": 1}
    assert status_counts(pd.Series([], dtype=object)) == dict.fromkeys(STATUSES, 0)
