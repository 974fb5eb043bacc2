"""Stage ``calibrate`` (between locate and gate): extrinsics, camera time offsets and the arm's DH fitted to
the recordings' LED observations (pipeline.calibration.fit), then applied where params ask.

``camera.source: calibrated``, ``sync.camera_time_offset_s: calibrated`` and ``gate.model: calibrated``
choose what the gate uses. A time offset and extrinsics correct the measurement; the calibrated model changes
the reference, which makes the gate a detection-quality gate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.gate.checks import assign_status, rmse_m
from pipeline.geometry.kinematics import POSE_COLUMNS, forward_pose
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import apply_transform
from pipeline.params import Params, first_pass_params, wants_calibration  # noqa: F401 (re-exported)
from pipeline.records import RecordingResult
from pipeline.stages.locate import CAMERA_COLUMNS
from pipeline.stages.sync import JOINT_COLUMNS, interpolate


def calibrate_stage(results: Sequence[RecordingResult], params: Params, robot: Robot):
    """Fit a calibration to the usable frames of ``results`` (-> pipeline.calibration.fit.Calibration)."""
    from pipeline.calibration.fit import calibrate, observations_from_samples

    ok = [r for r in results if isinstance(r, RecordingResult) and r.joints is not None]
    if not ok:
        raise DataError("no usable recording to calibrate from")
    samples = pd.concat([r.samples for r in ok], ignore_index=True)
    joint_streams = {r.recording: (r.joints.stamp_ns, r.joints.positions) for r in ok}
    optical2world = {r.recording: np.asarray(r.summary["camera"]["optical2world"], dtype=np.float64) for r in ok}
    observations = observations_from_samples(samples, joint_streams, optical2world, params.split)
    offset = params.sync.camera_time_offset_s
    return calibrate(
        observations, robot, params.calibrate, initial_time_offset_s=0.0 if offset == "calibrated" else float(offset)
    )


def apply_calibration(result: RecordingResult, params: Params, nominal: Robot, calibration) -> RecordingResult:
    """The recording's samples re-synced, re-located and re-gated with what params take from the calibration."""
    samples = result.samples.copy()
    rec = result.recording
    offset = params.sync.camera_time_offset_s
    offset_s = float(calibration.camera_time_offset_s.get(rec, 0.0)) if offset == "calibrated" else float(offset)
    summary_camera = result.summary.get("camera") or {}
    if params.camera.source == "calibrated":
        opt2world, source = calibration.optical2world, "calibrated"
    else:
        opt2world, source = np.asarray(summary_camera["optical2world"], dtype=np.float64), summary_camera["source"]
    robot = calibration.robot if params.gate.model == "calibrated" else nominal

    stamps = samples["stamp_ns"].to_numpy(np.int64)
    at = stamps - np.int64(round(offset_s * 1e9))
    joints, gap_s, joints_ok = interpolate(result.joints.stamp_ns, result.joints.positions, at, params.sync)
    pose = np.full((len(samples), 6), np.nan)
    if joints_ok.any():
        pose[joints_ok] = forward_pose(robot, joints[joints_ok])
    optical = np.asarray(result.led_optical_m, dtype=np.float64)
    found_depth = np.all(np.isfinite(optical), axis=1)
    world = np.full_like(optical, np.nan)
    world[found_depth] = apply_transform(opt2world, optical[found_depth])
    rmse = rmse_m(pose[:, :3], world)
    status = assign_status(
        samples["led_u"].notna().to_numpy(),
        found_depth,
        joints_ok,
        world[:, 0],
        rmse,
        x_range_m=params.gate.x_range,
        allow_rmse_m=params.gate.allow_rmse,
    )
    for k, col in enumerate(JOINT_COLUMNS):
        samples[col] = joints[:, k]
    for k, col in enumerate(POSE_COLUMNS):
        samples[col] = pose[:, k]
    for k, col in enumerate(CAMERA_COLUMNS):
        samples[col] = world[:, k]
    samples["rmse"] = rmse
    samples["joint_gap_s"] = np.where(np.isfinite(gap_s), gap_s, np.nan)
    samples["status"] = status.astype(str)
    summary = dict(result.summary)
    summary["camera"] = {**summary_camera, "optical2world": np.asarray(opt2world).tolist(), "source": source}
    summary["calibration_applied"] = {
        "camera_source": source,
        "camera_time_offset_s": offset_s,
        "gate_model": params.gate.model,
    }
    from pipeline.io.tables import STATUSES
    from pipeline.stats import stats_mm

    summary["counts"] = {s: int((samples["status"] == s).sum()) for s in STATUSES}
    accepted = samples["status"] == "accepted"
    summary["rmse_mm"] = stats_mm(samples["rmse"].to_numpy(np.float64))
    summary["rmse_accepted_mm"] = stats_mm(samples.loc[accepted, "rmse"].to_numpy(np.float64))
    return replace(result, samples=samples, summary=summary)
