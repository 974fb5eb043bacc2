"""Stage ``split``: trajectories and trajectory-aware train/val/test splits over the gated samples."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.kinematics import tool2world
from pipeline.geometry.robot import Robot
from pipeline.io.frame import Frame, as_frame, nullable_ints
from pipeline.io.tables import JOINT_COLUMNS
from pipeline.params import SplitParams
from pipeline.split.trajectories import assign_splits, assign_trajectories


def split_stage(samples: Frame, params: SplitParams, robot: Robot | None = None) -> Frame:
    """``samples`` with ``trajectory_id`` and ``split`` set (a copy; rows and order unchanged). ``robot``: the
    nominal arm (the params' robot file), whose FK of the joints places trajectories in workspace regions
    (``split.stratify``) whatever calibration the labels came from; None: the labels' FK columns."""
    out = as_frame(samples).copy()
    if len(out):
        ids = np.asarray(assign_trajectories(out, params), dtype=np.int64)
        out["trajectory_id"] = nullable_ints(ids, np.zeros(len(ids), bool))
        positions = None if robot is None else nominal_positions(out, robot)
        out["split"] = assign_splits(out, params, positions)
    return out


def nominal_positions(samples: Frame, robot: Robot) -> np.ndarray:
    """The nominal arm's LED position (world, m) at each row's joints; NaN where a row has no joints."""
    q = as_frame(samples).values(JOINT_COLUMNS, np.float64)
    out = np.full((len(q), 3), np.nan)
    ok = np.isfinite(q).all(axis=1)
    if ok.any():
        out[ok] = tool2world(robot, q[ok])[:, :3, 3]
    return out
