"""Stage ``sync``: joints at each color frame's header stamp, and the stamp figures of every stream."""

from __future__ import annotations

import numpy as np

from pipeline.io.frame import Frame, as_frame
from pipeline.io.tables import JOINT_COLUMNS
from pipeline.params import SyncParams
from pipeline.records import IngestResult, SyncResult
from pipeline.sync.stamps import interpolate_joints, order_by_stamp, stamp_gaps

__all__ = ["interpolate", "sync_stage"]


def sync_stage(ing: IngestResult, params: SyncParams, time_offset_s: float = 0.0) -> SyncResult:
    """Joints interpolated between neighbouring samples by header stamp, at each frame's stamp minus the
    camera's time offset (header stamp = sense time + offset)."""
    order = order_by_stamp(ing.joints_stamp_ns)
    t = ing.joints_stamp_ns[order.order]
    pos = ing.joints[order.order]
    frames = as_frame(ing.frames)
    stamps = np.asarray(frames["stamp_ns"], np.int64)
    at = stamps - np.int64(round(time_offset_s * 1e9)) if time_offset_s else stamps
    joints, gap_s, ok = interpolate(t, pos, at, params)
    table = Frame({col: joints[:, k] for k, col in enumerate(JOINT_COLUMNS)}, length=len(at))
    table["joint_gap_s"] = np.where(np.isfinite(gap_s), gap_s, np.nan)
    table["joints_ok"] = ok
    n_gaps, longest = stamp_gaps(t)
    color_order = order_by_stamp(stamps)
    depth_order = order_by_stamp(ing.depth_stamps_ns)
    figures = {
        "joint_samples": int(t.size),
        "joint_gaps": n_gaps,
        "longest_joint_gap_s": longest,
        "method": params.method,
        "camera_time_offset_s": float(time_offset_s),
        "duplicate_stamps": {
            "joint_states": order.duplicates,
            "color": color_order.duplicates,
            "depth": depth_order.duplicates,
        },
        "backward_stamps": {
            "joint_states": order.backward,
            "color": int(np.count_nonzero(np.diff(_in_log_order(frames)) < 0)),
            "depth": depth_order.backward,
        },
        "zero_stamps": {"joint_states": order.zero, "color": color_order.zero, "depth": depth_order.zero},
        "depth_paired": int(np.asarray(frames["has_depth"], dtype=bool).sum()),
        "depth_missing": int((~np.asarray(frames["has_depth"], dtype=bool)).sum()),
        "frames_without_joints": int((~ok).sum()),
    }
    return SyncResult(table=table, figures=figures)


def _in_log_order(frames: Frame) -> np.ndarray:
    """The color frames' header stamps in log-time order (numpy's quicksort, as the stage always sorted)."""
    return np.asarray(frames["stamp_ns"])[np.argsort(np.asarray(frames["log_time_ns"]), kind="quicksort")]


def interpolate(t: np.ndarray, pos: np.ndarray, at: np.ndarray, params: SyncParams):
    """The configured method (linear between the two neighbours, or a local fit where sync.py offers one)."""
    if params.method == "linear":
        return interpolate_joints(t, pos, at, params.max_joint_gap_s)
    return interpolate_joints(t, pos, at, params.max_joint_gap_s, method=params.method)
