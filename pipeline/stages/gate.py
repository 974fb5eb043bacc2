"""Stage ``gate``: FK of the synced joints against the camera's LED position, one status per frame.

The result is the recording's rows of samples.parquet (trajectories and splits still empty).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.gate.checks import assign_status, rmse_m, status_detail
from pipeline.geometry.kinematics import POSE_COLUMNS, forward_pose
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import apply_transform
from pipeline.io.tables import load_schema
from pipeline.params import GateParams
from pipeline.readers.messages import TransformTree
from pipeline.records import IngestResult, LocateResult, SyncResult
from pipeline.stages.locate import CAMERA_COLUMNS
from pipeline.stages.sync import JOINT_COLUMNS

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
) -> pd.DataFrame:
    """FK, RMSE, the status of every frame and the online-vs-offline distance: the recording's samples rows."""
    sync_t, loc_t = synced.table, located.table
    joints = sync_t[list(JOINT_COLUMNS)].to_numpy(np.float64)
    pose = np.full((len(joints), 6), np.nan)
    ok = sync_t["joints_ok"].to_numpy(bool)
    if ok.any():
        pose[ok] = forward_pose(robot, joints[ok])
    cam_xyz = loc_t[list(CAMERA_COLUMNS)].to_numpy(np.float64)
    rmse = rmse_m(pose[:, :3], cam_xyz)
    status = assign_status(
        loc_t["led_found"].to_numpy(bool),
        loc_t["depth_ok"].to_numpy(bool),
        ok,
        cam_xyz[:, 0],
        rmse,
        x_range_m=gate.x_range,
        allow_rmse_m=gate.allow_rmse,
    )
    frames = ing.frames
    detail = status_detail(
        status,
        led_detected=frames["led_found"].to_numpy(bool),
        depth_paired=frames["has_depth"].to_numpy(bool),
        depth_valid_fraction=loc_t["depth_valid_fraction"].to_numpy(np.float64),
        joint_gap_s=sync_t["joint_gap_s"].to_numpy(np.float64),
        rmse=rmse,
    )
    schema_names = load_schema("samples").names
    df = pd.DataFrame(
        {
            "recording": ing.recording,
            "frame_index": frames["frame_index"].to_numpy(np.int32),
            "stamp_ns": frames["stamp_ns"].to_numpy(np.int64),
            "log_time_ns": frames["log_time_ns"].to_numpy(np.int64),
            "status": status.astype(str),
            "status_detail": detail,
        }
    )
    for k, col in enumerate(JOINT_COLUMNS):
        df[col] = joints[:, k]
    for k, col in enumerate(POSE_COLUMNS):
        df[col] = pose[:, k]
    for col in _DETECTION_COLUMNS:
        df[col] = loc_t[col].to_numpy(np.float64)
    for col in schema_names:  # further per-frame detector outputs the schema names (flags, figures)
        if col not in df.columns and col in loc_t.columns:
            df[col] = loc_t[col].to_numpy()
        elif col not in df.columns and col in frames.columns:
            df[col] = frames[col].to_numpy()
    has_depth = frames["has_depth"].to_numpy(bool)
    df["depth_stamp_ns"] = pd.array(frames["depth_stamp_ns"].to_numpy(np.int64), dtype="Int64")
    df.loc[~has_depth, "depth_stamp_ns"] = pd.NA
    for col in CAMERA_COLUMNS:
        df[col] = loc_t[col].to_numpy(np.float64)
    df["rmse"] = rmse
    df["joint_gap_s"] = sync_t["joint_gap_s"].to_numpy(np.float64)
    df["online_distance_m"] = online_distance(ing, cam_xyz, df["stamp_ns"].to_numpy(np.int64), world_frame)
    df["trajectory_id"] = pd.array([pd.NA] * len(df), dtype="Int64")
    df["split"] = pd.Series([None] * len(df), dtype=object)
    return df[schema_names]


def online_distance(ing: IngestResult, cam_xyz: np.ndarray, stamps: np.ndarray, world_frame: str) -> np.ndarray:
    """Distance between the online node's /camera/deprojection_position and armpipe's LED position."""
    out = np.full(len(stamps), np.nan)
    dep = ing.deprojected
    if dep.empty:
        return out
    pts = dep[["x", "y", "z"]].to_numpy(np.float64)
    frame_ids = dep["frame_id"].to_numpy()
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
