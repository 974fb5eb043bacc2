"""Stage sync: joints at the frame stamp minus the camera time offset (header stamp = sense time + offset)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from frames import pandas_of

from pipeline.stages.ingest import ingest_stage
from pipeline.stages.sync import sync_stage


def test_sync_takes_joints_at_the_stamp_minus_the_camera_time_offset(miscalibrated, repo_params):
    params = repo_params
    ing = pandas_of(ingest_stage(miscalibrated, params, params.load_robot()))
    truth = pd.read_parquet(miscalibrated.with_suffix(".truth.parquet"))
    cols = [f"joint_{i}" for i in range(1, 7)]
    errors = {}
    for offset in (0.0, 0.030):
        synced = pandas_of(sync_stage(ing, params.sync, offset))
        assert synced.figures["camera_time_offset_s"] == offset
        frames = pd.concat([ing.frames[["stamp_ns"]].reset_index(drop=True), synced.table], axis=1)
        m = frames.merge(truth, on="stamp_ns", suffixes=("", "_truth"))
        ok = m["joints_ok"].to_numpy(bool)
        assert ok.sum() > 50
        true_cols = [c for c in truth.columns if c.startswith("encoder_joint_")] or [f"{c}_truth" for c in cols]
        err = np.abs(m.loc[ok, cols].to_numpy() - m.loc[ok, true_cols].to_numpy()).max(axis=1)
        errors[offset] = float(np.percentile(err, 99))
    assert errors[0.030] < errors[0.0] / 3, errors
