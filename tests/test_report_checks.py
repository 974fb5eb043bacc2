"""pipeline.report.checks: the verdict's reasons from the typed summary and the samples' figures alone, no page
rendered: OK when every qa: threshold holds, and each reason with its figure and threshold when one does not."""

from __future__ import annotations

from dataclasses import replace

from pipeline.io.summary import BatchSummary, Camera, Sync, failed_summary
from pipeline.io.summary import RecordingSummary as Entry
from pipeline.report.checks import (
    SampleStats,
    SplitFigures,
    consistency_reasons,
    joint_gap_notes,
    qa_reasons,
)
from pipeline.report.qa import QaParams, Reason

QA = QaParams()


def _summary(**entries: Entry) -> BatchSummary:
    return BatchSummary(armpipe_version="0", params={}, recordings=entries, problems=())


def _read(source: str = "tf_static", problems: tuple[str, ...] = ()) -> Entry:
    return Entry(path="a.mcap", ok=True, frames=1000, camera=Camera(source=source), problems=problems)


GOOD = SampleStats(
    recordings=("a",),
    frames=1000,
    accepted=800,
    gated=850,
    near_gate=20,
    gate_mm=25.0,
    residuals={"a": ((1.0, 4.0), (-0.5, 3.0), (0.2, 5.0))},
    splits=(SplitFigures("train", 640, 12, 0.8), SplitFigures("val", 80, 3, 0.1), SplitFigures("test", 80, 3, 0.1)),
)


def _messages(reasons: list[Reason]) -> list[str]:
    return [r.message for r in reasons]


def test_a_dataset_that_meets_every_threshold_is_ok():
    assert qa_reasons(_summary(a=_read()), GOOD, QA) == []


def test_a_low_accepted_share_names_its_figure_and_threshold():
    (reason,) = qa_reasons(_summary(a=_read()), replace(GOOD, accepted=500), QA)
    assert reason == Reason(
        "low accepted share",
        figure="50.0 % of 1000 frames accepted",
        threshold=">= 70 % (qa.min_accepted_share)",
        section="status-counts",
        advice="see which status takes the frames, then the time lines and the contact sheet",
    )
    assert qa_reasons(_summary(a=_read()), replace(GOOD, accepted=500), replace(QA, min_accepted_share=0.5)) == []


def test_reasons_come_in_the_verdicts_order_with_the_reports_findings_last():
    summary = _summary(a=_read("params", problems=("topic /x: 2 zero header stamps",)), b=failed_summary("b", "bad"))
    stats = replace(
        GOOD,
        recordings=("a", "b"),
        accepted=0,
        near_gate=300,
        residuals={"a": ((12.0, 2.0), (0.0, 1.0), (0.0, 1.0))},
        splits=(SplitFigures("train", 0, 0, 0.8), SplitFigures("val", 0, 0, 0.1), SplitFigures("test", 0, 0, 0.0)),
        unknown_statuses=("weird",),
    )
    reasons = qa_reasons(summary, stats, QA)
    assert _messages(reasons) == [
        "1 of 2 recordings failed: b",
        "no frame was accepted",
        "2 problems reported by the pipeline",  # a's stamp line and b's error
        "camera pose taken from params (camera.world_to_camera_link), not /tf_static: a",
        "low accepted share",
        "many frames just above the gate (25 < RMSE <= 30 mm)",
        "systematic offset: calibrate (camera minus FK has a mean large against its spread)",
        "samples have unknown status values ['weird']",  # the report's own findings last
    ]
    assert reasons[5].figure == "300 of 850 gated frames (35.3 %)"
    assert reasons[6].figure == "a: x +12.0 mm (6.0 std)"
    # no accepted frame at all: splits are not "too small", there is nothing to split (and test was not asked for)


def test_small_splits_that_were_asked_for_are_a_reason():
    stats = replace(GOOD, splits=(*GOOD.splits[:2], SplitFigures("test", 30, 1, 0.1)))
    (reason,) = qa_reasons(_summary(a=_read()), stats, QA)
    assert reason.message == "splits too small to measure a model on"
    assert reason.figure == "test: 30 frames, 1 trajectory"
    not_asked = replace(GOOD, splits=(*GOOD.splits[:2], SplitFigures("test", 0, 0, 0.0)))
    assert qa_reasons(_summary(a=_read()), not_asked, QA) == []


def test_without_a_summary_or_frames_the_verdict_says_so():
    messages = _messages(qa_reasons(None, SampleStats(), QA))
    assert messages == [
        "qa/summary.json is not available: inventory, sync and reader problems were not checked",
        "no frames at all",
    ]
    allowed = replace(QA, allow_camera_from_params=True, max_failed_recordings=1)
    summary = _summary(a=_read("params"), b=failed_summary("b", "bad"))
    assert _messages(qa_reasons(summary, replace(GOOD, recordings=("a", "b")), allowed)) == [
        "1 problem reported by the pipeline"  # b's error line stays a pipeline problem
    ]


def _counted(**counts: int) -> Entry:
    return replace(_read(), counts=counts)


def test_the_reports_own_findings_are_decided_from_the_records():
    stats = replace(
        GOOD,
        recordings=("a",),
        counts={"a": {"accepted": 800, "led_not_found": 150, "weird": 50}},
        unknown_statuses=("weird",),
        splits=(GOOD.splits[0], SplitFigures("val", 0, 0, 0.1), SplitFigures("test", 0, 0, 0.0)),
        accepted_without_split=4,
        rejected_with_split=2,
        joint_std={"joint_1": 0.4, "joint_5": None, "joint_6": 2e-4},
    )
    summary = _summary(a=_counted(accepted=795, led_not_found=150, rmse_above_gate=55))
    reasons = consistency_reasons(summary, stats, QA)
    assert _messages(reasons) == [
        "samples have unknown status values ['weird']",
        "a: summary counts differ from samples.parquet (rmse_above_gate 55 vs 0, accepted 795 vs 800, weird 0 vs 50)",
        "split val is empty",  # test's fraction is 0: its emptiness was asked for
        "4 accepted frames have no split",
        "2 frames that are not accepted carry a split",
        "joint_6 is (near-)constant over accepted frames: a model cannot learn it and a scaler fitted on it divides "
        "by almost zero",
    ]
    assert reasons[-1].figure == "std 0.0002 rad" and reasons[-1].section == "joints"
    assert reasons[-1].threshold == ">= 0.001 rad (qa.constant_joint_std_rad)"
    # they are verdict reasons, after the thresholds' (val is also too small), and only qa_reasons decides
    verdict = qa_reasons(summary, stats, QA)
    assert _messages(verdict)[-len(reasons) :] == _messages(reasons)
    assert _messages(verdict)[0] == "splits too small to measure a model on"
    assert consistency_reasons(summary, stats, replace(QA, constant_joint_std_rad=1e-4))[-1].section == "workspace"


def test_a_consistent_dataset_has_no_findings_and_gaps_are_problems_not_reasons():
    summary = _summary(a=_counted(accepted=800, led_not_found=200))
    stats = replace(GOOD, counts={"a": {"accepted": 800, "led_not_found": 200}}, joint_std={"joint_1": 0.3})
    assert consistency_reasons(summary, stats, QA) == []
    assert consistency_reasons(None, stats, QA) == []  # no summary: nothing to compare the counts with
    gappy = _summary(a=replace(_read(), sync=Sync(joint_gaps=2, longest_joint_gap_s=0.24, frames_without_joints=14)))
    gappy = replace(gappy, params={"sync": {"max_joint_gap_s": 0.1}})
    (note,) = joint_gap_notes(gappy, ["a"])
    assert note.message == (
        "a: joint_states has 2 gaps longer than 5x its median period (longest 0.24 s; longer than "
        "sync.max_joint_gap_s 0.1 s); 14 frames have no joint state"
    )
    assert qa_reasons(gappy, GOOD, QA) == []


def test_each_calibration_fallback_is_a_reason_and_a_used_calibration_none():
    fallbacks = [
        "arm kept nominal: only 18 held-out frames to validate it (20 needed): record longer sessions",
        "a: camera time offset kept at +0.0 ms (too little motion): record the arm moving",
    ]
    fell_back = replace(_summary(a=_read()), calibration={"status": "partly calibrated", "fallbacks": fallbacks})
    assert qa_reasons(fell_back, GOOD, QA) == [Reason(f"calibration: {f}", section="calibration") for f in fallbacks]
    used = replace(_summary(a=_read()), calibration={"status": "calibrated", "fallbacks": []})
    assert qa_reasons(used, GOOD, QA) == []
