"""One ingested recording through sync -> locate -> gate, in memory (what ``armpipe run`` and its workers
call after ingest). The DVC commands never import it: each runs its own stage over the files the stages before
it wrote (pipeline.io.store)."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.robot import Robot
from pipeline.ingest.evidence import frame_evidence
from pipeline.io.frame import as_frame
from pipeline.io.summary import recording_summary
from pipeline.io.tables import OPTICAL_COLUMNS
from pipeline.params import Params, Pose
from pipeline.records import IngestResult, JointSamples, LocateResult, RecordingResult, SyncResult
from pipeline.stages.gate import gate_stage, led_candidates
from pipeline.stages.locate import locate_stage
from pipeline.stages.sync import sync_stage
from pipeline.sync.stamps import order_by_stamp


def finish_recording(
    ing: IngestResult,
    params: Params,
    robot: Robot,
    *,
    time_offset_s: float | None = None,
    calibrated_pose: Pose | None = None,
) -> RecordingResult:
    """sync -> locate -> gate; the time offset defaults to params' ``sync.camera_time_offset_s`` (a number)."""
    synced, located = sync_and_locate(ing, params, time_offset_s=time_offset_s, calibrated_pose=calibrated_pose)
    return result_from_stages(ing, synced, located, params, robot)


def sync_and_locate(
    ing: IngestResult, params: Params, *, time_offset_s: float | None = None, calibrated_pose: Pose | None = None
) -> tuple[SyncResult, LocateResult]:
    """The sync and locate stages of one ingested recording (what the DVC stages and the run cache store)."""
    if time_offset_s is None:
        offset = params.sync.camera_time_offset_s
        time_offset_s = 0.0 if offset == "calibrated" else float(offset)
    synced = sync_stage(ing, params.sync, time_offset_s)
    located = locate_stage(ing, params.depth, params.camera, calibrated_pose, detect=params.detect)
    return synced, located


def result_from_stages(
    ing: IngestResult, synced: SyncResult, located: LocateResult, params: Params, robot: Robot
) -> RecordingResult:
    samples = gate_stage(ing, synced, located, robot, params.gate, params.camera.world_frame)
    summary = recording_summary(ing, samples, synced.figures, located, params.topics.roles())
    order = order_by_stamp(ing.joints_stamp_ns).order
    return RecordingResult(
        recording=ing.recording,
        samples=samples,
        summary=summary,
        evidence=frame_evidence(ing),
        joints=JointSamples(stamp_ns=ing.joints_stamp_ns[order], positions=ing.joints[order]),
        led_optical_m=as_frame(located.table).values(OPTICAL_COLUMNS, np.float64),
        led_candidates=led_candidates(located),
    )


__all__ = ["finish_recording", "frame_evidence", "result_from_stages", "sync_and_locate"]
