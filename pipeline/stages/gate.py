"""Stage ``gate``: FK of the synced joints against the camera's LED position, one status per frame.

The result is the recording's rows of samples.parquet (trajectories and splits still empty) and its
qa/summary.json entry. With a calibration (stage ``calibrate``) the recording is gated again with what params
take from it (:func:`apply_calibration`): the camera pose, the camera's time offset, the calibrated arm; where a
second light moves on its own path (locate kept both lights), each frame's LED is then the light where the
calibrated FK through the calibrated camera puts it (vision.expected.calibrated_choice).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.gate.checks import assign_status, neighbour_allow_rmse_m, neighbour_rmse, rmse_m, status_detail
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import (
    FloatArray,
    apply_transform,
    invert_transform,
    optical2link_transform,
    placement,
)
from pipeline.io.frame import Frame, as_frame, notnull, nullable_ints, objects
from pipeline.io.summary import (
    CalibrationApplied,
    Camera,
    CameraMoveApplied,
    CameraSegmentApplied,
    Detection,
    RecordingSummary,
    regated_summary,
)
from pipeline.io.tables import CAMERA_COLUMNS, CANDIDATE_COLUMNS, JOINT_COLUMNS, POSE_COLUMNS, load_schema
from pipeline.params import GateParams, Params, allow_rmse_m
from pipeline.readers.messages import TransformTree
from pipeline.records import CameraModel, IngestResult, LocateResult, RecordingResult, SyncResult
from pipeline.sync.stamps import interpolate_joints
from pipeline.vision.depth import pixels_from_optical
from pipeline.vision.expected import calibrated_choice, calibrated_near_px

ONLINE_MATCH_NS = 20_000_000  # the online node's point pairs with a frame within 20 ms
# Per-frame detection columns carried from the ingest frames into samples when the schema has them.
_DETECTION_COLUMNS = ("led_u", "led_v", "led_confidence", "depth_m", "depth_valid_fraction")


def gate_stage(
    ing: IngestResult,
    synced: SyncResult,
    located: LocateResult,
    robot: Robot,
    gate: GateParams,
    world_frame: str = "world",
) -> Frame:
    """FK, RMSE, the status of every frame and the online-vs-offline distance: the recording's samples rows."""
    sync_t, loc_t = as_frame(synced.table), as_frame(located.table)
    joints = sync_t.values(JOINT_COLUMNS, np.float64)
    pose = np.full((len(joints), 6), np.nan)
    ok = np.asarray(sync_t["joints_ok"], bool)
    if ok.any():
        pose[ok] = forward_pose(robot, joints[ok])
    cam_xyz = loc_t.values(CAMERA_COLUMNS, np.float64)
    rmse = rmse_m(pose[:, :3], cam_xyz)
    status = assign_status(
        np.asarray(loc_t["led_found"], bool),
        np.asarray(loc_t["depth_ok"], bool),
        ok,
        cam_xyz[:, 0],
        rmse,
        x_range_m=gate.x_range,
        allow_rmse_m=allow_rmse_m(gate),
    )
    frames = as_frame(ing.frames)
    detail = status_detail(
        status,
        led_detected=np.asarray(frames["led_found"], bool),
        depth_paired=np.asarray(frames["has_depth"], bool),
        depth_valid_fraction=np.asarray(loc_t["depth_valid_fraction"], np.float64),
        joint_gap_s=np.asarray(sync_t["joint_gap_s"], np.float64),
        rmse=rmse,
        second_light=np.asarray(loc_t["led_second_light"], bool) if "led_second_light" in loc_t.columns else None,
    )
    schema_names = load_schema("samples").names
    df = Frame(
        {
            "recording": ing.recording,
            "frame_index": np.asarray(frames["frame_index"], np.int32),
            "stamp_ns": np.asarray(frames["stamp_ns"], np.int64),
            "log_time_ns": np.asarray(frames["log_time_ns"], np.int64),
            "status": status.astype(str),
            "status_detail": detail,
        }
    )
    for k, col in enumerate(JOINT_COLUMNS):
        df[col] = joints[:, k]
    for k, col in enumerate(POSE_COLUMNS):
        df[col] = pose[:, k]
    for col in _DETECTION_COLUMNS:
        df[col] = np.asarray(loc_t[col], np.float64)
    for col in schema_names:  # further per-frame detector outputs the schema names (flags, figures)
        if col not in df.columns and col in loc_t.columns:
            df[col] = np.asarray(loc_t[col])
        elif col not in df.columns and col in frames.columns:
            df[col] = np.asarray(frames[col])
    has_depth = np.asarray(frames["has_depth"], bool)
    df["depth_stamp_ns"] = nullable_ints(np.asarray(frames["depth_stamp_ns"], np.int64), ~has_depth)
    for col in CAMERA_COLUMNS:
        df[col] = np.asarray(loc_t[col], np.float64)
    df["rmse"] = rmse
    df["joint_gap_s"] = np.asarray(sync_t["joint_gap_s"], np.float64)
    df["online_distance_m"] = online_distance(ing, cam_xyz, np.asarray(df["stamp_ns"], np.int64), world_frame)
    df["trajectory_id"] = nullable_ints(np.zeros(len(df), np.int64), np.ones(len(df), bool))
    df["split"] = objects([None] * len(df))
    return df[schema_names]


def led_candidates(located: LocateResult) -> Frame | None:
    """The locate table's ``cand_*`` columns (both lights of every frame, RecordingResult.led_candidates) where
    locate kept them (a second light on its own path), else None."""
    table = as_frame(located.table)
    if not all(col in table.columns for col in CANDIDATE_COLUMNS) or not notnull(table["cand_a_u"]).any():
        return None
    return table[list(CANDIDATE_COLUMNS)]


def online_distance(ing: IngestResult, cam_xyz: np.ndarray, stamps: np.ndarray, world_frame: str) -> np.ndarray:
    """Distance between the online node's /camera/deprojection_position and armpipe's LED position."""
    out = np.full(len(stamps), np.nan)
    dep = as_frame(ing.deprojected)
    if dep.empty:
        return out
    pts = dep.values(("x", "y", "z"))
    frame_ids = np.asarray(dep["frame_id"])
    if np.any((frame_ids != world_frame) & (frame_ids != "")) and ing.tf_edges:
        tree = TransformTree()
        for edge in ing.tf_edges:
            tree.add(edge)
        for fid in set(frame_ids) - {world_frame, ""}:
            try:
                t = tree.lookup(world_frame, fid)
            except DataError:
                continue
            sel = frame_ids == fid
            pts[sel] = apply_transform(t, pts[sel])
    dstamps = np.asarray(dep["stamp_ns"], np.int64)
    order = np.argsort(dstamps, kind="stable")
    dstamps, pts = dstamps[order], pts[order]
    hi = np.clip(np.searchsorted(dstamps, stamps), 1, max(len(dstamps) - 1, 1))
    lo = np.maximum(hi - 1, 0)
    hi = np.minimum(hi, len(dstamps) - 1)
    pick = np.where(np.abs(stamps - dstamps[lo]) <= np.abs(dstamps[hi] - stamps), lo, hi)
    close = np.abs(dstamps[pick] - stamps) <= ONLINE_MATCH_NS
    d = np.linalg.norm(pts[pick] - cam_xyz, axis=1)
    out[close] = d[close]
    return out


def _placement(calibration: Any, recording: str, own_optical2world: FloatArray) -> FloatArray | None:
    """The recording's optical frame in the calibration reference's, for a recording the fit took through its own
    /tf_static (pipeline.stages.calibrate.one_camera_frame: calibration.json's ``fit.placed_by_tf_static``): its
    /tf_static against the pose the fit started from (the first recording's); else None."""
    if recording not in ((getattr(calibration, "fit", None) or {}).get("placed_by_tf_static") or ()):
        return None
    initial = np.asarray(calibration.camera_link2world_initial, dtype=np.float64) @ optical2link_transform()
    return placement(initial, own_optical2world)


def _placed(optical2world: FloatArray, placed: FloatArray | None) -> FloatArray:
    return optical2world if placed is None else optical2world @ placed


def apply_calibration(result: RecordingResult, params: Params, nominal: Robot, calibration: Any) -> RecordingResult:
    """The recording's samples re-synced, re-located and re-gated with what params take from ``calibration``
    (pipeline.calibration.fit.Calibration); its summary entry says what was applied."""
    samples = as_frame(result.samples).copy()
    rec = result.recording
    offset = params.sync.camera_time_offset_s
    offset_s = float(calibration.camera_time_offset_s.get(rec, 0.0)) if offset == "calibrated" else float(offset)
    camera = result.summary.camera or Camera()
    adopted = calibration.adopted or {}  # empty: a calibration written before adoption existed (all used)
    # a recording whose own /tf_static places the camera elsewhere than the calibration's reference recording
    # (a camera set up again between recordings) is seen through the calibrated pose moved as its /tf_static says
    placed = _placement(calibration, rec, np.asarray(camera.optical2world, dtype=np.float64))
    if params.camera.source == "calibrated" and adopted.get("camera", "calibrated") == "calibrated":
        opt2world, source = _placed(calibration.optical2world, placed), "calibrated"
    else:
        opt2world, source = np.asarray(camera.optical2world, dtype=np.float64), camera.source
    arm_used = params.gate.model == "calibrated" and adopted.get("arm", "calibrated") == "calibrated"
    robot = calibration.robot if arm_used else nominal
    auto_m = (adopted.get("gate") or {}).get("allow_rmse_m") if arm_used else None
    allow_m = allow_rmse_m(params.gate, auto_m)

    stamps = np.asarray(samples["stamp_ns"], np.int64)
    at = stamps - np.int64(round(offset_s * 1e9))
    sync = params.sync
    joints, gap_s, joints_ok = interpolate_joints(
        result.joints.stamp_ns, result.joints.positions, at, sync.max_joint_gap_s, method=sync.method
    )
    pose = np.full((len(samples), 6), np.nan)
    if joints_ok.any():
        pose[joints_ok] = forward_pose(robot, joints[joints_ok])
    optical = np.asarray(result.led_optical_m, dtype=np.float64)
    all_moves = getattr(calibration, "camera_moves", None)
    moves = all_moves if source == "calibrated" else None
    segment = np.zeros(len(samples), dtype=np.int64) if all_moves is None else all_moves.segment_index(rec, stamps)
    used = segment if moves is not None else np.zeros(len(samples), dtype=np.int64)
    seg_poses = {
        int(i): opt2world if moves is None else _placed(moves.segments[int(i)].optical2world, placed)
        for i in np.unique(used)
    }
    check = None
    located = np.isfinite(np.asarray(samples["led_u"], np.float64))
    if arm_used and source == "calibrated" and result.led_candidates is not None and camera.K and camera.width:
        # the other arm's LED: which light is where the calibrated FK through the calibrated camera puts it
        samples, optical, check = _calibrated_check(
            samples, optical, as_frame(result.led_candidates), pose, used, seg_poses, camera
        )
    found_depth = np.all(np.isfinite(optical), axis=1)
    world = np.full_like(optical, np.nan)
    for index, seg_pose in seg_poses.items():  # a moved camera: each frame through its segment's pose
        pick = found_depth & (used == index)
        world[pick] = apply_transform(seg_pose, optical[pick])
    if moves is not None and len(segment):
        opt2world = _placed(moves.segments[int(segment[0])].optical2world, placed)
    rmse = rmse_m(pose[:, :3], world)
    off_neighbours, neighbour_allow_m = None, None
    if params.gate.model == "calibrated" and params.gate.neighbour_check:
        deviation = neighbour_rmse(world - pose[:, :3], stamps)
        neighbour_allow_m = neighbour_allow_rmse_m(deviation, allow_m)
        off_neighbours = (deviation > neighbour_allow_m) & (rmse <= allow_m)
    status = assign_status(
        notnull(samples["led_u"]),
        found_depth,
        joints_ok,
        world[:, 0],
        rmse,
        x_range_m=params.gate.x_range,
        allow_rmse_m=allow_m,
        off_neighbours=off_neighbours,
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
    # Whether an LED was detected and a depth frame paired does not depend on the calibration: read them from the
    # first pass's details, so the kinds of every new status come from the same rule as the gate stage's.
    before = np.asarray(samples["status_detail"], object)
    # not found now: dropped by the first pass's other-arm check, or by the calibrated one (found before it)
    lost = ~np.isfinite(np.asarray(samples["led_u"], np.float64))
    samples["status_detail"] = status_detail(
        status,
        led_detected=before != "not_detected",
        depth_paired=before != "no_depth_frame",
        depth_valid_fraction=np.asarray(samples["depth_valid_fraction"], np.float64),
        joint_gap_s=np.asarray(samples["joint_gap_s"], np.float64),
        rmse=rmse,
        off_neighbours=off_neighbours,
        second_light=lost & ((before == "second_light") | located),
    )
    detail = np.asarray(samples["status_detail"], object)
    applied = CalibrationApplied(
        camera_source=source,
        camera_time_offset_s=offset_s,
        gate_model=params.gate.model,
        arm="calibrated" if arm_used else "nominal",
        gate_allow_rmse_m=allow_m,
        neighbour_allow_rmse_m=neighbour_allow_m,
        off_neighbours_frames=None if off_neighbours is None else int((detail == "off_neighbours").sum()),
        **camera_segments_applied(all_moves, rec, segment, source),
    )
    moved = replace(camera, optical2world=np.asarray(opt2world).tolist(), source=source)
    summary = regated_summary(result.summary, samples, moved, applied)
    if check is not None:
        summary = _with_calibrated_check(summary, check)
    return replace(result, samples=samples, summary=summary)


@dataclass(frozen=True)
class _CheckCounts:
    checked: int
    swapped: int
    recovered: int
    ambiguous: int
    off_expected: int  # of the frames locate had found
    near_px: float


def _calibrated_check(
    samples: Frame,
    optical: np.ndarray,
    candidates: Frame,
    pose: np.ndarray,
    segment: np.ndarray,
    seg_poses: dict[int, np.ndarray],
    camera: Camera,
) -> tuple[Frame, np.ndarray, _CheckCounts]:
    """Samples and optical points [N, 3] with each frame's LED chosen by where the calibrated FK (``pose``, the
    gate's) through the calibrated camera (its segment's pose, the recording's intrinsics) puts it
    (vision.expected.calibrated_choice): a frame whose light there is not the one locate chose (or that locate
    dropped) takes it, with its own depth; two lights there: not found. Frames left as they were keep every
    value to the bit."""
    model = CameraModel(
        width=int(camera.width or 0),
        height=int(camera.height or 0),
        K=np.asarray(camera.K, dtype=np.float64).reshape(3, 3),
        D=np.asarray(camera.D or [], dtype=np.float64),
        distortion_model=camera.distortion_model or "plumb_bob",
    )
    fk_optical = np.full((len(samples), 3), np.nan)
    for index, seg_pose in seg_poses.items():
        pick = segment == index
        fk_optical[pick] = apply_transform(invert_transform(seg_pose), pose[pick, :3])
    expected = pixels_from_optical(fk_optical, model)
    cand = {tag: {k: np.asarray(candidates[f"cand_{tag}_{k}"]) for k in _CANDIDATE_FIELDS} for tag in "ab"}
    uv = {tag: np.stack([cand[tag]["u"], cand[tag]["v"]], axis=1).astype(np.float64) for tag in "ab"}
    near_px = calibrated_near_px(model.width)
    choice = calibrated_choice(expected, uv["a"], uv["b"], near_px)
    led_u, led_v = np.asarray(samples["led_u"], np.float64), np.asarray(samples["led_v"], np.float64)
    found = np.isfinite(led_u)
    is_now = {tag: found & (led_u == uv[tag][:, 0]) & (led_v == uv[tag][:, 1]) for tag in "ab"}
    samples = samples.copy()
    optical = optical.copy()
    columns = {
        "led_u": led_u.copy(),
        "led_v": led_v.copy(),
        "depth_m": np.asarray(samples["depth_m"], np.float64).copy(),
        "depth_valid_fraction": np.asarray(samples["depth_valid_fraction"], np.float64).copy(),
    }
    occluded = np.asarray(samples["led_occluded"], bool).copy()
    swapped = recovered = 0
    for k, tag in enumerate("ab"):
        take = (choice.pick == k) & ~is_now[tag]
        swapped += int((take & found).sum())
        recovered += int((take & ~found).sum())
        columns["led_u"][take], columns["led_v"][take] = uv[tag][take, 0], uv[tag][take, 1]
        columns["depth_m"][take] = cand[tag]["depth_m"][take]
        columns["depth_valid_fraction"][take] = cand[tag]["valid_fraction"][take]
        optical[take] = np.stack([cand[tag][f"optical_{c}"] for c in "xyz"], axis=1)[take]
        occluded[take] = cand[tag]["occluded"][take].astype(bool)
    # two lights there, or a light but none there (this arm's LED not among them): not found
    drop = (choice.ambiguous | choice.off_expected) & found
    for col in columns:
        columns[col][drop] = np.nan
    optical[drop] = np.nan
    occluded[drop] = False
    for col, values in columns.items():
        samples[col] = values
    samples["led_occluded"] = occluded
    counts = _CheckCounts(
        int(choice.checked.sum()),
        swapped,
        recovered,
        int(choice.ambiguous.sum()),
        int((choice.off_expected & found).sum()),
        near_px,
    )
    return samples, optical, counts


_CANDIDATE_FIELDS = ("u", "v", "depth_m", "valid_fraction", "optical_x", "optical_y", "optical_z", "occluded")


def _with_calibrated_check(summary: RecordingSummary, check: _CheckCounts) -> RecordingSummary:
    """The entry's detection figures and problems with the calibrated check's counts."""
    detection = replace(
        summary.detection or Detection(),
        calibrated_checked_frames=check.checked,
        calibrated_swapped_frames=check.swapped,
        calibrated_recovered_frames=check.recovered,
        calibrated_ambiguous_frames=check.ambiguous,
        calibrated_off_expected_frames=check.off_expected,
    )
    problems = tuple(summary.problems or ())
    if check.ambiguous or check.off_expected:
        problems = (
            *problems,
            f"{check.ambiguous + check.off_expected} frames led_not_found by where the calibrated FK through the "
            f"calibrated camera puts this arm's LED ({check.ambiguous} with two lights within {check.near_px:g} px "
            f"of it, {check.off_expected} with none)",
        )
    return replace(summary, detection=detection, problems=problems)


def camera_segments_applied(moves: Any, recording: str, segment: np.ndarray, source: str) -> dict[str, Any]:
    """CalibrationApplied's ``camera_segments`` and ``camera_moves`` for a recording of a batch whose camera
    moved (pipeline.calibration.moves.CameraMoves); {} when it did not (the entry stays as it was)."""
    if moves is None:
        return {}
    found, _ = moves.for_recording(recording)
    seen = sorted({int(i) for i in np.unique(segment)})
    return {
        "camera_moves": tuple(
            CameraMoveApplied(
                time_s=m.time_s, stamp_ns=m.stamp_ns, shift_mm=m.shift_mm, step_mm=m.step_mm, step_deg=m.step_deg
            )
            for m in found
        ),
        "camera_segments": tuple(
            CameraSegmentApplied(
                index=i,
                frames=int((segment == i).sum()),
                first_stamp_ns=moves.segments[i].first_stamp_ns
                if moves.segments[i].first_recording == recording
                else None,
                world_to_camera_link=dict(moves.segments[i].world_to_camera_link),
                used=source == "calibrated",
            )
            for i in seen
        ),
    }
