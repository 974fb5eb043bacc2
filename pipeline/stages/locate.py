"""Stage ``locate``: robust depth at each detected LED, deprojection, and the LED's position in the world.

The camera pose comes from the recording's /tf_static, params' ``camera.world_to_camera_link`` or a
calibration (``camera.source``); when /tf_static was asked for but cannot give it, the pose falls back to
params and a problem line says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.geometry.transforms import apply_transform
from pipeline.ingest.evidence import WINDOW_HALF_PX, window_array
from pipeline.io.frame import Frame, as_frame
from pipeline.io.tables import CAMERA_COLUMNS, CANDIDATE_COLUMNS, OPTICAL_COLUMNS
from pipeline.params import CameraParams, Pose
from pipeline.records import IngestResult, LocateResult
from pipeline.vision.depth import DepthParams, depths_from_windows, optical_from_pixels
from pipeline.vision.detect import DetectParams, _jumps, cross_frame_checks
from pipeline.vision.expected import expected_position_checks
from pipeline.vision.projection import camera_optical2world

__all__ = ["locate_stage", "optical2world"]


def optical2world(
    ing: IngestResult, camera: CameraParams, calibrated: Pose | None = None
) -> tuple[np.ndarray, str, list[str]]:
    """The optical frame in the world, where it came from, and a problem line when it fell back to params."""
    return camera_optical2world(ing.camera, ing.tf_edges, camera, calibrated)


def locate_stage(
    ing: IngestResult,
    depth: DepthParams,
    camera: CameraParams,
    calibrated_pose: Pose | None = None,
    detect: DetectParams | None = None,
) -> LocateResult:
    """LED depth (robust, from the kept window), its optical-frame point and its world position per frame.

    The detections first pass the checks across frames (``detect.cross_frame_checks``: a static false LED is
    replaced by the frame's runner-up or dropped, jumps are marked ``led_jump``), then the check against where
    the FK hint expects the LED (``vision.expected``: the other arm's LED is never taken for it; a frame where
    the choice is ambiguous is not found, and counted)."""
    frames = as_frame(ing.frames)
    n = len(frames)
    depth_m = np.full(n, np.nan)
    valid_fraction = np.full(n, np.nan)

    def column(name: str, default: object) -> np.ndarray:  # ingests written before these columns lack them
        return np.asarray(frames[name]) if name in frames.columns else np.full(n, default)

    stamps = np.asarray(frames["stamp_ns"], np.int64)
    params = detect or DetectParams()
    # First, which light is this arm's LED by where the FK hint expects it (vision.expected): the other arm's
    # LED can pass within tens of pixels, and while this arm dwells it moves (which the static check below
    # would take for the LED moving past a static false one).
    raw_u, raw_v = np.asarray(frames["led_u"], np.float64), np.asarray(frames["led_v"], np.float64)
    raw_found = np.asarray(frames["led_found"], bool)
    alt_u, alt_v = column("led_alt_u", np.nan).astype(np.float64), column("led_alt_v", np.nan).astype(np.float64)
    occ, alt_occ = column("led_occluded", False).astype(bool), column("led_alt_occluded", False).astype(bool)
    expected = expected_position_checks(
        raw_u,
        raw_v,
        raw_found,
        alt_u,
        alt_v,
        column("led_hint_u", np.nan).astype(np.float64),
        column("led_hint_v", np.nan).astype(np.float64),
        stamps,
        column("led_hint_depth_m", np.nan).astype(np.float64),
    )
    take_alt = raw_found & expected.take_alt
    dropped = raw_found & (expected.ambiguous | expected.off_expected)
    vouched = raw_found & expected.checked & ~dropped  # the expected check found this choice where FK puts it
    first_u, other_u = np.where(take_alt, alt_u, raw_u), np.where(take_alt, raw_u, alt_u)
    first_v, other_v = np.where(take_alt, alt_v, raw_v), np.where(take_alt, raw_v, alt_v)
    first_occ, other_occ = np.where(take_alt, alt_occ, occ), np.where(take_alt, occ, alt_occ)
    checked = cross_frame_checks(
        first_u,
        first_v,
        raw_found & ~dropped,
        stamps,
        params,
        other_u,
        other_v,
        first_occ,
        other_occ,
    )
    # the static check rules only where the expected check could not
    static_false = checked.static_false & ~vouched
    found = np.where(vouched, True, checked.found)
    u = np.where(vouched, first_u, checked.u)
    v = np.where(vouched, first_v, checked.v)
    occluded = np.where(vouched, first_occ, checked.occluded)
    jump = checked.jump
    if vouched.any() and (checked.static_false & vouched).any():
        jump = _jumps(u, v, found, stamps, params.jump_px)
    # frames whose final position is the detector's runner-up read the runner-up's depth window
    swapped = found & (take_alt | (static_false & (u == other_u)))
    has_depth = np.asarray(frames["has_depth"], bool)
    windows = np.asarray(frames["depth_window"])
    du_all = u - np.asarray(frames["window_u0"], np.float64)
    dv_all = v - np.asarray(frames["window_v0"], np.float64)
    if swapped.any() and "alt_depth_window" in frames.columns:
        windows = windows.copy()
        windows[swapped] = np.asarray(frames["alt_depth_window"])[swapped]
        du_all[swapped] = u[swapped] - np.asarray(frames["alt_window_u0"], np.float64)[swapped]
        dv_all[swapped] = v[swapped] - np.asarray(frames["alt_window_v0"], np.float64)[swapped]
    with_window = np.flatnonzero(found & has_depth & np.array([len(b) > 0 for b in windows], dtype=bool))
    if with_window.size:
        stacked = np.stack([window_array(windows[i]) for i in with_window])
        depth_m[with_window], valid_fraction[with_window] = depths_from_windows(
            stacked, 1.0, du_all[with_window], dv_all[with_window], depth
        )
    depth_ok = found & has_depth & np.isfinite(depth_m)
    xyz_optical = np.full((n, 3), np.nan)
    xyz_world = np.full((n, 3), np.nan)
    opt2world, source, problems = optical2world(ing, camera, calibrated_pose)
    if ing.camera is not None and np.any(depth_ok):
        xyz_optical[depth_ok] = optical_from_pixels(u[depth_ok], v[depth_ok], depth_m[depth_ok], ing.camera)
        xyz_world[depth_ok] = apply_transform(opt2world, xyz_optical[depth_ok])
    table = Frame(
        {
            "led_found": found,
            "led_u": np.where(found, u, np.nan),
            "led_v": np.where(found, v, np.nan),
            "led_confidence": np.asarray(frames["led_confidence"], np.float64),
            "depth_m": depth_m,
            "depth_valid_fraction": valid_fraction,
            "depth_ok": depth_ok,
            "led_occluded": occluded,
            "led_jump": jump,
            "led_second_light": dropped,
        }
    )
    for k, col in enumerate(OPTICAL_COLUMNS):
        table[col] = xyz_optical[:, k]
    for k, col in enumerate(CAMERA_COLUMNS):
        table[col] = xyz_world[:, k]
    # both lights of every frame, each read in its own depth window, for the gate's check against the
    # calibrated references (vision.expected.calibrated_choice): only where a second light moves on its own path
    cands = _candidates(ing, depth, raw_found) if expected.checked.any() else {}
    for col in CANDIDATE_COLUMNS:
        table[col] = cands.get(col, np.zeros(n, bool) if col.endswith("_occluded") else np.full(n, np.nan))
    conf = np.asarray(frames["led_confidence"], np.float64)
    n_ambiguous = int((dropped & expected.ambiguous).sum())
    n_off = int((dropped & expected.off_expected).sum())
    figures = {
        "found_rate": float(found.mean()) if n else 0.0,
        "confidence_median": float(np.nanmedian(conf[found])) if found.any() else None,
        "confidence_hist": _hist(conf[np.isfinite(conf)], 0.0, 1.0, 20),
        "camera_transform_source": source if np.any(depth_ok) else "none",
        "window_half_px": WINDOW_HALF_PX,
        "occluded_frames": int(checked.occluded.sum()),
        "static_false_led_frames": int(static_false.sum()),
        "jump_frames": int(jump.sum()),
        # the check against the FK hint's expected position (vision.expected)
        "expected_checked_frames": int(expected.checked.sum()),
        "second_light_swapped_frames": int(take_alt.sum()),
        "second_light_ambiguous_frames": n_ambiguous,
        "off_expected_frames": n_off,
    }
    if dropped.any():
        problems = [
            *problems,
            f"{int(dropped.sum())} frames led_not_found: a light found, but not told for this arm's LED by where "
            f"FK expects it ({n_ambiguous} with two lights there or the place in doubt, {n_off} with none there)",
        ]
    return LocateResult(
        table=table, optical2world=opt2world, camera_source=source, figures=figures, problems=tuple(problems)
    )


def _candidates(ing: IngestResult, depth: DepthParams, found: np.ndarray) -> dict[str, np.ndarray]:
    """The ``cand_a_*`` (the detector's choice) and ``cand_b_*`` (its runner-up) columns: pixel, depth and
    valid fraction read in the candidate's own depth window, optical point, occlusion; NaN where none."""
    frames = as_frame(ing.frames)
    n = len(frames)
    has_depth = np.asarray(frames["has_depth"], bool)
    out: dict[str, np.ndarray] = {}
    for tag, u_col, v_col, window_col, u0_col, v0_col, occ_col in (
        ("a", "led_u", "led_v", "depth_window", "window_u0", "window_v0", "led_occluded"),
        ("b", "led_alt_u", "led_alt_v", "alt_depth_window", "alt_window_u0", "alt_window_v0", "led_alt_occluded"),
    ):
        u = np.asarray(frames[u_col], np.float64) if u_col in frames.columns else np.full(n, np.nan)
        v = np.asarray(frames[v_col], np.float64) if v_col in frames.columns else np.full(n, np.nan)
        here = found & np.isfinite(u) & np.isfinite(v)
        u, v = np.where(here, u, np.nan), np.where(here, v, np.nan)
        depth_m, valid = np.full(n, np.nan), np.full(n, np.nan)
        if window_col in frames.columns:
            windows = np.asarray(frames[window_col])
            rows = np.flatnonzero(here & has_depth & np.array([len(b) > 0 for b in windows], dtype=bool))
            if rows.size:
                stacked = np.stack([window_array(windows[i]) for i in rows])
                du = u[rows] - np.asarray(frames[u0_col], np.float64)[rows]
                dv = v[rows] - np.asarray(frames[v0_col], np.float64)[rows]
                depth_m[rows], valid[rows] = depths_from_windows(stacked, 1.0, du, dv, depth)
        optical = np.full((n, 3), np.nan)
        ok = np.isfinite(depth_m)
        if ing.camera is not None and ok.any():
            optical[ok] = optical_from_pixels(u[ok], v[ok], depth_m[ok], ing.camera)
        occluded = np.asarray(frames[occ_col], bool) if occ_col in frames.columns else np.zeros(n, bool)
        out.update(
            {
                f"cand_{tag}_u": u,
                f"cand_{tag}_v": v,
                f"cand_{tag}_depth_m": depth_m,
                f"cand_{tag}_valid_fraction": valid,
                f"cand_{tag}_optical_x": optical[:, 0],
                f"cand_{tag}_optical_y": optical[:, 1],
                f"cand_{tag}_optical_z": optical[:, 2],
                f"cand_{tag}_occluded": occluded & here,
            }
        )
    return out


def _hist(values: np.ndarray, lo: float, hi: float, bins: int) -> dict[str, Any]:
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}
