"""Stage ``calibrate`` (between locate and gate): extrinsics, camera time offsets and the arm's DH fitted to
the recordings' LED observations (pipeline.calibration.fit); the gate stage then applies what params ask for
(pipeline.stages.gate.apply_calibration).

``camera.source: calibrated``, ``sync.camera_time_offset_s: calibrated`` and ``gate.model: calibrated``
choose what the gate uses. A time offset and extrinsics correct the measurement; the calibrated model changes
the reference, which makes the gate a detection-quality gate.

The fit needs no gate: a frame is usable when it has an LED, depth at it, joints and a camera x in range (what
the gate calls ``rmse_above_gate`` or ``accepted``), which sync and locate already say. So the DVC stage reads
only ingest, sync and locate, and ``armpipe run`` gives the fit the same frames from its gated samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.gate.checks import assign_status
from pipeline.geometry.robot import Robot
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS
from pipeline.params import GateParams, Params, first_pass_params, wants_calibration  # noqa: F401 (re-exported)
from pipeline.records import IngestResult, LocateResult, RecordingResult, SyncResult

_FRAME_COLUMNS = ("recording", "stamp_ns", "status", *CAMERA_COLUMNS, *JOINT_COLUMNS)


@dataclass(frozen=True)
class CalibrationInput:
    """One recording as the fit sees it: per color frame (``frames``: recording, stamp_ns, status, depth_3D_*,
    joint_1..6), its raw joint stream in stamp order, and the optical -> world pose depth_3D_* were computed with."""

    recording: str
    frames: pd.DataFrame
    joint_stamp_ns: np.ndarray
    joints: np.ndarray
    optical2world: np.ndarray


def input_from_stages(
    ing: IngestResult, synced: SyncResult, located: LocateResult, gate: GateParams
) -> CalibrationInput:
    """A recording's fit input from what ingest, sync and locate wrote (the DVC stage's path)."""
    sync_t, loc_t = synced.table, located.table
    camera = loc_t[list(CAMERA_COLUMNS)].to_numpy(np.float64)
    n = len(camera)
    status = assign_status(  # rmse 0 passes the gate: only the checks before it decide
        loc_t["led_found"].to_numpy(bool),
        loc_t["depth_ok"].to_numpy(bool),
        sync_t["joints_ok"].to_numpy(bool),
        camera[:, 0],
        np.zeros(n),
        x_range_m=gate.x_range,
        allow_rmse_m=np.inf,
    )
    frames = pd.DataFrame({"recording": ing.recording, "stamp_ns": ing.frames["stamp_ns"].to_numpy(np.int64)})
    frames["status"] = status.astype(str)
    for k, col in enumerate(CAMERA_COLUMNS):
        frames[col] = camera[:, k]
    for col in JOINT_COLUMNS:
        frames[col] = sync_t[col].to_numpy(np.float64)
    from pipeline.sync.stamps import order_by_stamp

    order = order_by_stamp(ing.joints_stamp_ns).order
    return CalibrationInput(
        ing.recording, frames, ing.joints_stamp_ns[order], ing.joints[order], np.asarray(located.optical2world)
    )


def input_from_result(result: RecordingResult) -> CalibrationInput:
    """A recording's fit input from its first-pass result in memory (``armpipe run``'s path): the same frames."""
    return CalibrationInput(
        result.recording,
        result.samples[list(_FRAME_COLUMNS)],
        result.joints.stamp_ns,
        result.joints.positions,
        np.asarray(result.summary.camera.optical2world, dtype=np.float64),
    )


def calibrate_stage(results: Sequence[RecordingResult], params: Params, robot: Robot):
    """Fit a calibration to the usable frames of ``results`` (-> pipeline.calibration.fit.Calibration)."""
    ok = [r for r in results if isinstance(r, RecordingResult) and r.joints is not None]
    return fit_calibration([input_from_result(r) for r in ok], params, robot)


def fit_calibration(inputs: Sequence[CalibrationInput], params: Params, robot: Robot):
    """The fit over every recording's input, in recording order (where they were read changes nothing)."""
    from pipeline.calibration.fit import calibrate, observations_from_samples

    if not inputs:
        raise DataError("no usable recording to calibrate from")
    inputs = sorted(inputs, key=lambda i: i.recording)
    samples = pd.concat([i.frames[list(_FRAME_COLUMNS)] for i in inputs], ignore_index=True)
    joint_streams = {i.recording: (i.joint_stamp_ns, i.joints) for i in inputs}
    optical2world = {i.recording: np.asarray(i.optical2world, dtype=np.float64) for i in inputs}
    observations = observations_from_samples(samples, joint_streams, optical2world, params.split)
    offset = params.sync.camera_time_offset_s
    initial = 0.0 if offset == "calibrated" else float(offset)
    calibration = calibrate(observations, robot, params.calibrate, initial_time_offset_s=initial)
    if not params.calibrate.camera_moves:
        return calibration
    from pipeline.calibration.moves import detect_camera_moves

    calibration, moves = detect_camera_moves(
        observations, robot, calibration, params.calibrate, initial_time_offset_s=initial
    )
    return calibration if moves is None else replace(calibration, camera_moves=moves)
