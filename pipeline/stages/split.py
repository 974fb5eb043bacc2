"""Stage ``split``: trajectories and trajectory-aware train/val/test splits over the gated samples."""

from __future__ import annotations

import numpy as np

from pipeline.io.frame import Frame, as_frame, nullable_ints
from pipeline.params import SplitParams
from pipeline.split.trajectories import assign_splits, assign_trajectories


def split_stage(samples: Frame, params: SplitParams) -> Frame:
    """``samples`` with ``trajectory_id`` and ``split`` set (a copy; rows and order unchanged)."""
    out = as_frame(samples).copy()
    if len(out):
        ids = np.asarray(assign_trajectories(out, params), dtype=np.int64)
        out["trajectory_id"] = nullable_ints(ids, np.zeros(len(ids), bool))
        out["split"] = assign_splits(out, params)
    return out
