"""Stage ``locate``: robust depth at each detected LED, deprojection, and the LED's position in the world.

The camera pose comes from the recording's /tf_static, params' ``camera.world_to_camera_link`` or a
calibration (``camera.source``); when /tf_static was asked for but cannot give it, the pose falls back to
params and a problem line says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.geometry.transforms import apply_transform
from pipeline.ingest.evidence import WINDOW_HALF_PX, window_array
from pipeline.io.tables import CAMERA_COLUMNS, OPTICAL_COLUMNS
from pipeline.params import CameraParams, Pose
from pipeline.records import IngestResult, LocateResult
from pipeline.vision.depth import DepthParams, depths_from_windows, optical_from_pixels
from pipeline.vision.detect import DetectParams, cross_frame_checks
from pipeline.vision.projection import camera_optical2world

__all__ = ["CAMERA_COLUMNS", "OPTICAL_COLUMNS", "locate_stage", "optical2world"]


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
    replaced by the frame's runner-up or dropped, jumps are marked ``led_jump``)."""
    frames = ing.frames
    n = len(frames)
    depth_m = np.full(n, np.nan)
    valid_fraction = np.full(n, np.nan)

    def column(name: str, default: object) -> np.ndarray:  # ingests written before these columns lack them
        return frames[name].to_numpy() if name in frames.columns else np.full(n, default)

    checked = cross_frame_checks(
        frames["led_u"].to_numpy(np.float64),
        frames["led_v"].to_numpy(np.float64),
        frames["led_found"].to_numpy(bool),
        frames["stamp_ns"].to_numpy(np.int64),
        detect or DetectParams(),
        column("led_alt_u", np.nan).astype(np.float64),
        column("led_alt_v", np.nan).astype(np.float64),
        column("led_occluded", False).astype(bool),
        column("led_alt_occluded", False).astype(bool),
    )
    found, u, v = checked.found, checked.u, checked.v
    has_depth = frames["has_depth"].to_numpy(bool)
    windows = frames["depth_window"].to_numpy()
    du_all = u - frames["window_u0"].to_numpy(np.float64)
    dv_all = v - frames["window_v0"].to_numpy(np.float64)
    # frames that took the runner-up (a static false LED was chosen first) read the runner-up's window
    swapped = found & checked.static_false
    if swapped.any() and "alt_depth_window" in frames.columns:
        windows = windows.copy()
        windows[swapped] = frames["alt_depth_window"].to_numpy()[swapped]
        du_all[swapped] = u[swapped] - frames["alt_window_u0"].to_numpy(np.float64)[swapped]
        dv_all[swapped] = v[swapped] - frames["alt_window_v0"].to_numpy(np.float64)[swapped]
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
    table = pd.DataFrame(
        {
            "led_found": found,
            "led_u": np.where(found, u, np.nan),
            "led_v": np.where(found, v, np.nan),
            "led_confidence": frames["led_confidence"].to_numpy(np.float64),
            "depth_m": depth_m,
            "depth_valid_fraction": valid_fraction,
            "depth_ok": depth_ok,
            "led_occluded": checked.occluded,
            "led_jump": checked.jump,
        }
    )
    for k, col in enumerate(OPTICAL_COLUMNS):
        table[col] = xyz_optical[:, k]
    for k, col in enumerate(CAMERA_COLUMNS):
        table[col] = xyz_world[:, k]
    conf = frames["led_confidence"].to_numpy(np.float64)
    figures = {
        "found_rate": float(found.mean()) if n else 0.0,
        "confidence_median": float(np.nanmedian(conf[found])) if found.any() else None,
        "confidence_hist": _hist(conf[np.isfinite(conf)], 0.0, 1.0, 20),
        "camera_transform_source": source if np.any(depth_ok) else "none",
        "window_half_px": WINDOW_HALF_PX,
        "occluded_frames": int(checked.occluded.sum()),
        "static_false_led_frames": int(checked.static_false.sum()),
        "jump_frames": int(checked.jump.sum()),
    }
    return LocateResult(
        table=table, optical2world=opt2world, camera_source=source, figures=figures, problems=tuple(problems)
    )


def _hist(values: np.ndarray, lo: float, hi: float, bins: int) -> dict[str, Any]:
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}
