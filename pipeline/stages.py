"""The per-recording stages as plain functions: ingest -> sync -> detect (locate in 3D) -> gate.

``process_recording`` chains them in memory (what ``armpipe run`` and the Dask workers call); the DVC
stages call the same functions with their inputs and outputs on disk.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.depth import DepthParams, depths_from_windows, optical_from_pixels
from pipeline.errors import DataError
from pipeline.gate import assign_status, rmse_m
from pipeline.geometry import apply_transform, optical2link_transform, transform_from_xyz_rpy
from pipeline.ingest import WINDOW_HALF_PX, IngestResult, crop_array, ingest_recording, window_array
from pipeline.kinematics import POSE_COLUMNS, forward_pose
from pipeline.messages import TransformTree
from pipeline.params import Params
from pipeline.robot import Robot
from pipeline.schema import STATUSES, load_schema
from pipeline.sync import interpolate_joints, order_by_stamp, stamp_gaps

JOINT_COLUMNS = tuple(f"joint_{i}" for i in range(1, 7))
CAMERA_COLUMNS = ("depth_3D_x", "depth_3D_y", "depth_3D_z")
ONLINE_MATCH_NS = 20_000_000  # the online node's point pairs with a frame within 20 ms


def sync_stage(ing: IngestResult, params: Params) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Joints at each color stamp (linear interpolation between neighbouring samples by header stamp)."""
    max_gap = float(params.section("sync")["max_joint_gap_s"])
    order = order_by_stamp(ing.joints_stamp_ns)
    t = ing.joints_stamp_ns[order.order]
    pos = ing.joints[order.order]
    frames = ing.frames
    stamps = frames["stamp_ns"].to_numpy(np.int64)
    joints, gap_s, ok = interpolate_joints(t, pos, stamps, max_gap)
    out = pd.DataFrame(joints, columns=list(JOINT_COLUMNS))
    out["joint_gap_s"] = np.where(np.isfinite(gap_s), gap_s, np.nan)
    out["joints_ok"] = ok
    n_gaps, longest = stamp_gaps(t)
    color_order = order_by_stamp(stamps)
    depth_order = order_by_stamp(ing.depth_stamps_ns)
    figures = {
        "joint_samples": int(t.size),
        "joint_gaps": n_gaps,
        "longest_joint_gap_s": longest,
        "duplicate_stamps": {
            "joint_states": order.duplicates,
            "color": color_order.duplicates,
            "depth": depth_order.duplicates,
        },
        "backward_stamps": {
            "joint_states": order.backward,
            "color": int(np.count_nonzero(np.diff(frames.sort_values("log_time_ns")["stamp_ns"].to_numpy()) < 0)),
            "depth": depth_order.backward,
        },
        "zero_stamps": {"joint_states": order.zero, "color": color_order.zero, "depth": depth_order.zero},
        "depth_paired": int(frames["has_depth"].sum()),
        "depth_missing": int((~frames["has_depth"]).sum()),
        "frames_without_joints": int((~ok).sum()),
    }
    return out, figures


def optical2world(ing: IngestResult, params: Params) -> tuple[np.ndarray, str]:
    """The camera's optical frame in the world: from the recording's /tf_static, else from params."""
    cam = params.section("camera")
    world = cam.get("world_frame", "world")
    optical = (ing.camera.frame_id if ing.camera and ing.camera.frame_id else "") or cam.get("optical_frame")
    if ing.tf_edges:
        tree = TransformTree()
        for edge in ing.tf_edges:
            tree.add(edge)
        try:
            return tree.lookup(world, optical), "tf_static"
        except DataError:
            pass
    w2c = cam["world_to_camera_link"]
    link2world = transform_from_xyz_rpy(w2c["xyz"], w2c["rpy"])
    return link2world @ optical2link_transform(), "params"


def locate_stage(ing: IngestResult, params: Params) -> tuple[pd.DataFrame, dict[str, Any]]:
    """LED depth (robust, from the kept window) and its position in the world per color frame."""
    dp = DepthParams.from_params(params.section("depth"))
    frames = ing.frames
    n = len(frames)
    depth = np.full(n, np.nan)
    valid_fraction = np.full(n, np.nan)
    found = frames["led_found"].to_numpy(bool)
    u = frames["led_u"].to_numpy(np.float64)
    v = frames["led_v"].to_numpy(np.float64)
    has_depth = frames["has_depth"].to_numpy(bool)
    windows = frames["depth_window"].to_numpy()
    du_all = u - frames["window_u0"].to_numpy(np.float64)
    dv_all = v - frames["window_v0"].to_numpy(np.float64)
    with_window = np.flatnonzero(found & has_depth & np.array([len(b) > 0 for b in windows], dtype=bool))
    if with_window.size:
        stacked = np.stack([window_array(windows[i]) for i in with_window])
        depth[with_window], valid_fraction[with_window] = depths_from_windows(
            stacked, 1.0, du_all[with_window], dv_all[with_window], dp
        )
    depth_ok = found & has_depth & np.isfinite(depth)
    xyz_world = np.full((n, 3), np.nan)
    source = "none"
    if ing.camera is not None and np.any(depth_ok):
        opt2world, source = optical2world(ing, params)
        pts = optical_from_pixels(u[depth_ok], v[depth_ok], depth[depth_ok], ing.camera)
        xyz_world[depth_ok] = apply_transform(opt2world, pts)
    out = pd.DataFrame(
        {
            "led_found": found,
            "led_u": np.where(found, u, np.nan),
            "led_v": np.where(found, v, np.nan),
            "led_confidence": frames["led_confidence"].to_numpy(np.float64),
            "depth_m": depth,
            "depth_valid_fraction": valid_fraction,
            "depth_ok": depth_ok,
        }
    )
    for k, col in enumerate(CAMERA_COLUMNS):
        out[col] = xyz_world[:, k]
    conf = frames["led_confidence"].to_numpy(np.float64)
    figures = {
        "found_rate": float(found.mean()) if n else 0.0,
        "confidence_median": float(np.nanmedian(conf[found])) if found.any() else None,
        "confidence_hist": _hist(conf[np.isfinite(conf)], 0.0, 1.0, 20),
        "camera_transform_source": source,
        "window_half_px": WINDOW_HALF_PX,
    }
    return out, figures


def gate_stage(
    ing: IngestResult, synced: pd.DataFrame, located: pd.DataFrame, robot: Robot, params: Params
) -> pd.DataFrame:
    """FK, RMSE, the status of every frame and the online-vs-offline distance: the recording's samples rows."""
    gate = params.section("gate")
    joints = synced[list(JOINT_COLUMNS)].to_numpy(np.float64)
    pose = np.full((len(joints), 6), np.nan)
    ok = synced["joints_ok"].to_numpy(bool)
    if ok.any():
        pose[ok] = forward_pose(robot, joints[ok])
    cam_xyz = located[list(CAMERA_COLUMNS)].to_numpy(np.float64)
    rmse = rmse_m(pose[:, :3], cam_xyz)
    status = assign_status(
        located["led_found"].to_numpy(bool),
        located["depth_ok"].to_numpy(bool),
        ok,
        cam_xyz[:, 0],
        rmse,
        x_range_m=float(gate["x_range"]),
        allow_rmse_m=float(gate["allow_rmse"]),
    )
    frames = ing.frames
    df = pd.DataFrame(
        {
            "recording": ing.recording,
            "frame_index": frames["frame_index"].to_numpy(np.int32),
            "stamp_ns": frames["stamp_ns"].to_numpy(np.int64),
            "log_time_ns": frames["log_time_ns"].to_numpy(np.int64),
            "status": status.astype(str),
        }
    )
    for k, col in enumerate(JOINT_COLUMNS):
        df[col] = joints[:, k]
    for k, col in enumerate(POSE_COLUMNS):
        df[col] = pose[:, k]
    for col in ("led_u", "led_v", "led_confidence", "depth_m", "depth_valid_fraction"):
        df[col] = located[col].to_numpy(np.float64)
    df["depth_stamp_ns"] = pd.array(
        np.where(frames["has_depth"].to_numpy(bool), frames["depth_stamp_ns"].to_numpy(np.int64), 0),
        dtype="Int64",
    )
    df.loc[~frames["has_depth"].to_numpy(bool), "depth_stamp_ns"] = pd.NA
    for col in CAMERA_COLUMNS:
        df[col] = located[col].to_numpy(np.float64)
    df["rmse"] = rmse
    df["joint_gap_s"] = synced["joint_gap_s"].to_numpy(np.float64)
    df["online_distance_m"] = online_distance(ing, cam_xyz, df["stamp_ns"].to_numpy(np.int64), params)
    df["trajectory_id"] = pd.array([pd.NA] * len(df), dtype="Int64")
    df["split"] = pd.Series([None] * len(df), dtype=object)
    return df[load_schema("samples").names]


def online_distance(ing: IngestResult, cam_xyz: np.ndarray, stamps: np.ndarray, params: Params) -> np.ndarray:
    """Distance between the online node's /camera/deprojection_position and armpipe's LED position."""
    out = np.full(len(stamps), np.nan)
    dep = ing.deprojected
    if dep.empty:
        return out
    world = params.section("camera").get("world_frame", "world")
    pts = dep[["x", "y", "z"]].to_numpy(np.float64)
    frame_ids = dep["frame_id"].to_numpy()
    if np.any((frame_ids != world) & (frame_ids != "")) and ing.tf_edges:
        tree = TransformTree()
        for edge in ing.tf_edges:
            tree.add(edge)
        for fid in set(frame_ids) - {world, ""}:
            try:
                t = tree.lookup(world, fid)
            except DataError:
                continue
            sel = frame_ids == fid
            pts[sel] = apply_transform(t, pts[sel])
    dstamps = dep["stamp_ns"].to_numpy(np.int64)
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


def _hist(values: np.ndarray, lo: float, hi: float, bins: int) -> dict[str, list]:
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def _stats_mm(values_m: np.ndarray) -> dict[str, Any]:
    v = values_m[np.isfinite(values_m)] * 1000.0
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def stamp_problems(sync_fig: dict[str, Any], topics: dict[str, str]) -> list[str]:
    """One line per stream whose header stamps had to be repaired (what sync did about it included)."""
    lines = []
    what = {
        "duplicate_stamps": "{n} duplicate header stamps ({fix})",
        "backward_stamps": "{n} header stamps go backwards in log order (ordered by header stamp)",
        "zero_stamps": "{n} zero header stamps ({fix})",
    }
    fixes = {
        "duplicate_stamps": {"color": "each frame keeps its row", "default": "the first logged is used"},
        "zero_stamps": {"color": "kept, they cannot be synced", "default": "those samples are skipped"},
    }
    for key, template in what.items():
        for role, n in sorted(sync_fig.get(key, {}).items()):
            if n:
                fix = fixes.get(key, {}).get(role, fixes.get(key, {}).get("default", ""))
                lines.append(f"topic {topics.get(role, role)} ({role}): " + template.format(n=n, fix=fix))
    return lines


def recording_summary(
    ing: IngestResult,
    samples: pd.DataFrame,
    sync_fig: dict[str, Any],
    locate_fig: dict[str, Any],
    topics: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The recording's entry in qa/summary.json (its counts come from ``samples`` itself)."""
    counts = {s: int((samples["status"] == s).sum()) for s in STATUSES}
    inventory = dict(ing.inventory)
    topic_lat = {role: ing.latency[role] for role in ("joint_states", "color", "depth") if role in ing.latency}
    accepted = samples["status"] == "accepted"
    return {
        "path": ing.path,
        "format": ing.format,
        "ok": True,
        "error": None,
        "truncated": ing.truncated,
        "inventory": inventory,
        "frames": len(samples),
        "counts": counts,
        "sync": {"latency_ms": topic_lat, **sync_fig},
        "detection": locate_fig,
        "online_vs_offline_mm": _stats_mm(samples["online_distance_m"].to_numpy(np.float64)),
        "rmse_mm": _stats_mm(samples["rmse"].to_numpy(np.float64)),
        "rmse_accepted_mm": _stats_mm(samples.loc[accepted, "rmse"].to_numpy(np.float64)),
        "problems": list(ing.problems) + stamp_problems(sync_fig, topics or {}),
    }


@dataclass
class RecordingResult:
    recording: str
    samples: pd.DataFrame
    summary: dict[str, Any]
    crops: dict[int, np.ndarray]  # frame_index -> RGB crop, for the contact sheet


def process_recording(path: str | Path, params: Params, robot: Robot, *, threads: int = 2) -> RecordingResult:
    """ingest -> sync -> detect -> gate for one recording, in memory."""
    ing = ingest_recording(path, params, robot.joint_names, threads=threads)
    return finish_recording(ing, params, robot)


def finish_recording(ing: IngestResult, params: Params, robot: Robot) -> RecordingResult:
    synced, sync_fig = sync_stage(ing, params)
    located, locate_fig = locate_stage(ing, params)
    samples = gate_stage(ing, synced, located, robot, params)
    summary = recording_summary(ing, samples, sync_fig, locate_fig, params.topics)
    crops = {int(i): crop_array(b) for i, b in zip(ing.frames["frame_index"], ing.frames["crop"], strict=True) if b}
    return RecordingResult(recording=ing.recording, samples=samples, summary=summary, crops=crops)
