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

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.gate.checks import assign_status
from pipeline.geometry.robot import Robot
from pipeline.io.frame import Frame, as_frame, notnull
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS
from pipeline.params import GateParams, Params, first_pass_params, wants_calibration  # noqa: F401 (re-exported)
from pipeline.records import IngestResult, LocateResult, RecordingResult, SyncResult

log = logging.getLogger(__name__)

_FRAME_COLUMNS = ("recording", "stamp_ns", "status", *CAMERA_COLUMNS, *JOINT_COLUMNS)


@dataclass(frozen=True)
class CalibrationInput:
    """One recording as the fit sees it: per color frame (``frames``: recording, stamp_ns, status, depth_3D_*,
    joint_1..6), its raw joint stream in stamp order, and the optical -> world pose depth_3D_* were computed with."""

    recording: str
    frames: Frame
    joint_stamp_ns: np.ndarray
    joints: np.ndarray
    optical2world: np.ndarray
    # per frame: two lights were seen where one LED is (locate's cand_b_*: another arm's LED passing), None: none
    two_lights: np.ndarray | None = None
    camera_source: str = "tf_static"  # where optical2world came from (a params pose is a guess, not a placement)


def input_from_stages(
    ing: IngestResult, synced: SyncResult, located: LocateResult, gate: GateParams
) -> CalibrationInput:
    """A recording's fit input from what ingest, sync and locate wrote (the DVC stage's path)."""
    sync_t, loc_t = as_frame(synced.table), as_frame(located.table)
    camera = loc_t.values(CAMERA_COLUMNS, np.float64)
    n = len(camera)
    status = assign_status(  # rmse 0 passes the gate: only the checks before it decide
        np.asarray(loc_t["led_found"], bool),
        np.asarray(loc_t["depth_ok"], bool),
        np.asarray(sync_t["joints_ok"], bool),
        camera[:, 0],
        np.zeros(n),
        x_range_m=gate.x_range,
        allow_rmse_m=np.inf,
    )
    frames = Frame({"recording": ing.recording, "stamp_ns": np.asarray(as_frame(ing.frames)["stamp_ns"], np.int64)})
    frames["status"] = status.astype(str)
    for k, col in enumerate(CAMERA_COLUMNS):
        frames[col] = camera[:, k]
    for col in JOINT_COLUMNS:
        frames[col] = np.asarray(sync_t[col], np.float64)
    from pipeline.sync.stamps import order_by_stamp

    order = order_by_stamp(ing.joints_stamp_ns).order
    return CalibrationInput(
        ing.recording,
        frames,
        ing.joints_stamp_ns[order],
        ing.joints[order],
        np.asarray(located.optical2world),
        _two_lights(loc_t if "cand_b_u" in loc_t.columns else None),
        str(located.camera_source),
    )


def _two_lights(candidates: Frame | None) -> np.ndarray | None:
    """Frames where locate kept a second light (its ``cand_b_u``), or None when no frame has one."""
    if candidates is None or "cand_b_u" not in candidates.columns:
        return None
    two = notnull(as_frame(candidates)["cand_b_u"])
    return two if two.any() else None


def input_from_result(result: RecordingResult) -> CalibrationInput:
    """A recording's fit input from its first-pass result in memory (``armpipe run``'s path): the same frames."""
    return CalibrationInput(
        result.recording,
        as_frame(result.samples)[list(_FRAME_COLUMNS)],
        result.joints.stamp_ns,
        result.joints.positions,
        np.asarray(result.summary.camera.optical2world, dtype=np.float64),
        _two_lights(result.led_candidates),
        str(result.summary.camera.source),
    )


def calibrate_stage(results: Sequence[RecordingResult], params: Params, robot: Robot):
    """Fit a calibration to the usable frames of ``results`` (-> pipeline.calibration.fit.Calibration)."""
    ok = [r for r in results if isinstance(r, RecordingResult) and r.joints is not None]
    return fit_calibration([input_from_result(r) for r in ok], params, robot)


def fit_calibration(inputs: Sequence[CalibrationInput], params: Params, robot: Robot):
    """The fit over every recording's input, in recording order (where they were read changes nothing), with
    what a run may use of it in ``adopted`` (pipeline.calibration.adopt). A batch that cannot support the fit
    gets the nominal references for what could not be estimated (first the arm, then everything), never an
    error: its ``adopted["fallbacks"]`` say which and why."""
    from dataclasses import replace

    from pipeline.calibration.adopt import KINEMATIC_GROUPS, adoption, rejection, static_detections
    from pipeline.calibration.fit import (
        calibrate,
        calibration_to_dict,
        detection_spread,
        nominal_calibration,
        observations_from_samples,
    )

    if not inputs:
        raise DataError("no usable recording to calibrate from")
    inputs = sorted(inputs, key=lambda i: i.recording)
    names = [i.recording for i in inputs]
    optical2world = {i.recording: np.asarray(i.optical2world, dtype=np.float64) for i in inputs}
    offset = params.sync.camera_time_offset_s
    initial = 0.0 if offset == "calibrated" else float(offset)
    full = tuple(params.calibrate.fit)
    reduced = tuple(g for g in full if g not in KINEMATIC_GROUPS)
    attempts = [full] + ([reduced] if reduced and reduced != full else [])
    rejected: list[str] = []
    placed: list[str] = []
    last = None
    try:
        samples = Frame.concat([i.frames[list(_FRAME_COLUMNS)] for i in inputs])
        joint_streams = {i.recording: (i.joint_stamp_ns, i.joints) for i in inputs}
        weights = _dwell_weights(samples, params)
        sources = {i.recording: i.camera_source for i in inputs}
        observations, placed = one_camera_frame(
            observations_from_samples(samples, joint_streams, optical2world, params.split, weights), sources
        )
    except DataError as err:
        observations = None
        rejected.append(f"calibration not estimated ({err.problem}): record the LED in view while the arm moves")
    if observations is not None:
        static = static_detections(detection_spread(observations, robot, params.calibrate))
        if static is not None:  # nothing to fit the arm or the camera to
            observations = None
            rejected.append(static)
    for k, groups in enumerate(attempts if observations is not None else []):
        try:
            cal = calibrate(observations, robot, replace(params.calibrate, fit=groups), initial_time_offset_s=initial)
        except DataError as err:
            rejected.append(f"calibration not estimated ({err.problem}): record the LED in view while the arm moves")
            break
        if params.calibrate.camera_moves and "camera" in groups:
            two_lights = {i.recording: i.two_lights for i in inputs if i.two_lights is not None}
            groups_params = replace(params.calibrate, fit=groups)
            cal = with_camera_moves(observations, robot, cal, groups_params, initial, two_lights)
        fitted = calibration_to_dict(cal)
        why = rejection(fitted)
        if why is None:
            # the recordings seen through their own /tf_static (the gate moves the calibrated pose for them alone)
            fit_info = {**cal.fit, "placed_by_tf_static": placed} if placed else cal.fit
            return replace(cal, adopted=adoption(fitted, groups, names, rejected), fit=fit_info)
        what = "arm kept nominal" if k == 0 and len(attempts) > 1 else "calibration not used"
        if k > 0:
            what = "camera and clock offsets kept nominal too"
        rejected.append(f"{what}: {why}")
        last = cal
    adopted = adoption(None, (), names, rejected)
    return nominal_calibration(robot, optical2world[names[0]], names, initial, last, adopted)


def one_camera_frame(observations: Sequence[Any], sources: Mapping[str, str]) -> tuple[list[Any], list[str]]:
    """Every recording's measured LEDs in the first recording's optical frame, through each one's own
    /tf_static, and the recordings so placed: a recording whose /tf_static places the camera elsewhere (a camera
    set up again between two recordings, its /tf_static updated) is taken as that camera, where the fit's one
    camera pose is otherwise the same for every recording's own optical frame. The gate sees such a recording
    through the calibrated pose moved as its /tf_static says (pipeline.stages.gate.apply_calibration). Only
    /tf_static against /tf_static: a camera pose from params (a recording without /tf_static) is a guess of the
    same camera, and recordings with the first's /tf_static are unchanged."""
    from pipeline.geometry.transforms import placement

    if not observations:
        return list(observations), []
    first = observations[0]
    reference = np.asarray(first.optical2world, dtype=np.float64)
    out, placed = [first], []
    measured = sources.get(first.recording) == "tf_static"
    for o in observations[1:]:
        rel = placement(reference, o.optical2world) if measured and sources.get(o.recording) == "tf_static" else None
        if rel is not None:
            angle = float(np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
            log.info(
                "%s: its /tf_static places the camera %.1f mm / %.2f deg from %s's: its LEDs taken through it",
                o.recording,
                float(np.linalg.norm(rel[:3, 3])) * 1000.0,
                angle,
                first.recording,
            )
            o = replace(o, optical2world=reference)  # led_world_m stays: its optical points are now in the first's
            placed.append(o.recording)
        out.append(o)
    return out, placed


def _dwell_weights(samples: Frame, params: Params) -> np.ndarray | None:
    """``dwells.calibrate_weights``: each dwell's usable frames weighed by 1 / its measured spread, relative to
    the median dwell's (pipeline.split.dwells.frame_weights); None (every frame 1) when off."""
    if not params.dwells.calibrate_weights:
        return None
    from pipeline.calibration.fit import USABLE_STATUSES
    from pipeline.split.dwells import frame_weights

    return frame_weights(samples, params.split, params.dwells, USABLE_STATUSES)


def with_camera_moves(observations, robot: Robot, calibration, calibrate_params, initial: float, two_lights=None):
    """``calibration`` refitted with one camera pose per segment when its residuals show camera moves
    (pipeline.calibration.moves; its ``camera_moves`` then say where), else ``calibration`` itself."""
    from pipeline.calibration.moves import detect_camera_moves

    refit, moves = detect_camera_moves(
        observations, robot, calibration, calibrate_params, initial_time_offset_s=initial, two_lights=two_lights
    )
    return calibration if moves is None else replace(refit, camera_moves=moves)
