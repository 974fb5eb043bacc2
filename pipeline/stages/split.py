"""Stage ``split``: trajectories and trajectory-aware train/val/test splits over the gated samples."""

from __future__ import annotations

import pandas as pd

from pipeline.params import SplitParams
from pipeline.split.trajectories import assign_splits, assign_trajectories


def split_stage(samples: pd.DataFrame, params: SplitParams) -> pd.DataFrame:
    """``samples`` with ``trajectory_id`` and ``split`` set (a copy; rows and order unchanged)."""
    out = samples.copy()
    if len(out):
        out["trajectory_id"] = pd.array(assign_trajectories(out, params).to_numpy(), dtype="Int64")
        out["split"] = assign_splits(out, params).astype(object).where(lambda s: s.notna(), None)
    return out
