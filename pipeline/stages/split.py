"""Stage ``split``: trajectories and trajectory-aware train/val/test splits over the gated samples."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.geometry.kinematics import tool2world
from pipeline.geometry.robot import Robot
from pipeline.io.tables import JOINT_COLUMNS
from pipeline.params import SplitParams
from pipeline.split.trajectories import assign_splits, assign_trajectories


def split_stage(samples: pd.DataFrame, params: SplitParams, robot: Robot | None = None) -> pd.DataFrame:
    """``samples`` with ``trajectory_id`` and ``split`` set (a copy; rows and order unchanged). ``robot``: the
    nominal arm (the params' robot file), whose FK of the joints places trajectories in workspace regions
    (``split.stratify``) whatever calibration the labels came from; None: the labels' FK columns."""
    out = samples.copy()
    if len(out):
        out["trajectory_id"] = pd.array(assign_trajectories(out, params).to_numpy(), dtype="Int64")
        positions = None if robot is None else nominal_positions(out, robot)
        out["split"] = assign_splits(out, params, positions).astype(object).where(lambda s: s.notna(), None)
    return out


def nominal_positions(samples: pd.DataFrame, robot: Robot) -> np.ndarray:
    """The nominal arm's LED position (world, m) at each row's joints; NaN where a row has no joints."""
    q = samples[list(JOINT_COLUMNS)].to_numpy(dtype=np.float64)
    out = np.full((len(q), 3), np.nan)
    ok = np.isfinite(q).all(axis=1)
    if ok.any():
        out[ok] = tool2world(robot, q[ok])[:, :3, 3]
    return out
