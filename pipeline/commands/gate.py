"""``armpipe gate`` (DVC stage ``gate``): the gated samples of every recording, data/gated.parquet, and every
recording's qa/summary.json entry beside it (data/gate_summary.json), from what ingest, sync, locate and
calibrate wrote; the stages after it read those two files and never gate again."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.io.frame import Frame
from pipeline.io.store import GATE_SUMMARY, read_index, read_ingest, read_locate, read_sync
from pipeline.io.summary import RecordingSummary, failed_summary, recording_summary, write_recording_summaries
from pipeline.io.tables import OPTICAL_COLUMNS, empty_frame, write_parquet
from pipeline.params import Params
from pipeline.records import JointSamples, RecordingResult


def gate_summary_path(samples_out: Path) -> Path:
    """data/gate_summary.json beside data/gated.parquet."""
    return Path(samples_out).parent / GATE_SUMMARY


def dvc_gate(
    ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path, calibration_dir: Path | None = None
) -> None:
    from pipeline.params import first_pass_params, wants_calibration
    from pipeline.stages.gate import apply_calibration, gate_stage, led_candidates
    from pipeline.sync.stamps import order_by_stamp

    first = first_pass_params(params)  # sync and locate ran with these; a calibration is applied after
    robot = params.load_robot()
    calibration = None
    note = calibration_dir / "calibration.json" if calibration_dir is not None else None
    no_fit = note is not None and note.is_file() and '"calibrated": false' in note.read_text(encoding="utf-8")
    if calibration_dir is not None and wants_calibration(params) and not no_fit:  # no_fit: no usable recording
        from pipeline.calibration.fit import load_calibration

        calibration = load_calibration(calibration_dir)
    index = read_index(ingest_dir)
    parts: list[Frame] = []
    entries: dict[str, RecordingSummary] = {}
    for rec in index["recordings"]:
        ing = read_ingest(ingest_dir / rec, evidence=False)  # the evidence is the report's, read there
        synced, located = read_sync(sync_dir, rec), read_locate(locate_dir, rec)
        samples = gate_stage(ing, synced, located, robot, first.gate, first.camera.world_frame)
        summary = recording_summary(ing, samples, synced.figures, located, first.topics.roles())
        if calibration is not None:
            order = order_by_stamp(ing.joints_stamp_ns).order
            result = RecordingResult(
                recording=rec,
                samples=samples,
                summary=summary,
                joints=JointSamples(stamp_ns=ing.joints_stamp_ns[order], positions=ing.joints[order]),
                led_optical_m=located.table.values(OPTICAL_COLUMNS, np.float64),
                led_candidates=led_candidates(located),
            )
            result = apply_calibration(result, params, robot, calibration)
            samples, summary = result.samples, result.summary
        parts.append(samples)
        entries[rec] = summary
    entries.update({f["recording"]: failed_summary(f["path"], f["error"]) for f in index["failed"]})
    gated = Frame.concat(parts) if parts else empty_frame("samples")
    write_parquet(gated, out, "samples")
    write_recording_summaries(gate_summary_path(out), entries)
