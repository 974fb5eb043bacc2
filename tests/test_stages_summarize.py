"""Stage summarize: a recording's summary.json entry counts what its samples hold and names repaired stamps."""

from __future__ import annotations

import pandas as pd

from pipeline.io.tables import STATUSES
from pipeline.run.recording import process_recording
from pipeline.stages.summarize import stamp_problems, status_counts


def test_summary_counts_are_the_samples_counts(small_session, repo_params):
    result = process_recording(small_session, repo_params, repo_params.load_robot())
    counts = result.summary["counts"]
    assert counts == {s: int((result.samples["status"] == s).sum()) for s in STATUSES}
    assert result.summary["frames"] == len(result.samples)
    assert result.summary["camera"]["source"] == "tf_static"
    assert len(result.summary["camera"]["optical2world"]) == 4


def test_stamp_problems_name_the_topic_and_what_was_done():
    figures = {"duplicate_stamps": {"color": 2, "joint_states": 0}, "zero_stamps": {"joint_states": 3}}
    lines = stamp_problems(figures, {"color": "/cam", "joint_states": "/joints"})
    assert lines == [
        "topic /cam (color): 2 duplicate header stamps (each frame keeps its row)",
        "topic /joints (joint_states): 3 zero header stamps (those samples are skipped)",
    ]


def test_status_counts_list_every_status_in_the_contracts_order_and_nothing_else():
    column = pd.Series(["accepted", "led_not_found", None, "accepted", "not_a_status"], dtype="str")
    counts = status_counts(column)
    assert list(counts) == list(STATUSES)
    assert counts == {**dict.fromkeys(STATUSES, 0), "accepted": 2, "led_not_found": 1}
    assert status_counts(pd.Series([], dtype=object)) == dict.fromkeys(STATUSES, 0)
