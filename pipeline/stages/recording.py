"""One ingested recording through sync -> locate -> gate, in memory (what ``armpipe run`` and its workers
call after ingest), and the result the DVC stages rebuild from their hand-offs on disk (pipeline.io.store)."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.robot import Robot
from pipeline.ingest.evidence import CROP_PX, THUMBNAIL_SCALE, StoredFrameEvidence, crop_origin, window_array
from pipeline.params import Params, Pose
from pipeline.records import FrameEvidence, IngestResult, JointSamples, LocateResult, RecordingResult, SyncResult
from pipeline.stages.gate import gate_stage
from pipeline.stages.locate import OPTICAL_COLUMNS, locate_stage
from pipeline.stages.summarize import recording_summary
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
    if time_offset_s is None:
        offset = params.sync.camera_time_offset_s
        time_offset_s = 0.0 if offset == "calibrated" else float(offset)
    synced = sync_stage(ing, params.sync, time_offset_s)
    located = locate_stage(ing, params.depth, params.camera, calibrated_pose, detect=params.detect)
    return result_from_stages(ing, synced, located, params, robot)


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
        led_optical_m=located.table[list(OPTICAL_COLUMNS)].to_numpy(np.float64),
    )


def frame_evidence(ing: IngestResult) -> dict[int, FrameEvidence]:
    """Crop, thumbnail and depth window of every frame (views on the ingest bytes: nothing is copied; each
    thumbnail is decoded only when read)."""
    frames = ing.frames
    thumb_shape = tuple(ing.thumbnail_shape)
    has_thumbs = "thumbnail" in frames.columns and len(thumb_shape) == 3
    out: dict[int, FrameEvidence] = {}
    cols = [frames[c].to_numpy() for c in ("frame_index", "crop", "led_u", "led_v", "depth_window")]
    thumbs = frames["thumbnail"].to_numpy() if has_thumbs else [b""] * len(frames)
    u0s = frames["window_u0"].to_numpy()
    v0s = frames["window_v0"].to_numpy()
    for i, (idx, crop, u, v, window) in enumerate(zip(*cols, strict=True)):
        if not crop:
            continue
        thumb = thumbs[i]
        out[int(idx)] = StoredFrameEvidence(  # the thumbnail stays as ingest keeps it (JPEG) until read
            crop=np.frombuffer(crop, dtype=np.uint8).reshape(CROP_PX, CROP_PX, 3),
            crop_origin=_crop_origin(ing, float(u), float(v)),
            thumbnail=(thumb, thumb_shape) if thumb else None,
            thumbnail_scale=THUMBNAIL_SCALE,
            depth_window_m=window_array(window) if window else None,
            window_origin=(int(u0s[i]), int(v0s[i])),
        )
    return out


def _crop_origin(ing: IngestResult, u: float, v: float) -> tuple[int, int]:
    width, height = (ing.camera.width, ing.camera.height) if ing.camera else (0, 0)
    return crop_origin(width, height, u, v, CROP_PX)


__all__ = ["finish_recording", "frame_evidence", "result_from_stages"]
