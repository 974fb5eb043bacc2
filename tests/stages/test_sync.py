"""Stage sync: joints at the frame stamp minus the camera time offset (header stamp = sense time + offset)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.params import params_from_dict
from pipeline.run.recording import process_recording

ROOT = Path(__file__).resolve().parents[1]


def test_sync_takes_joints_at_the_stamp_minus_the_camera_time_offset(miscalibrated, repo_params):
    params = repo_params
    robot = params.load_robot()
    truth = pd.read_parquet(miscalibrated.with_suffix(".truth.parquet"))
    cols = [f"joint_{i}" for i in range(1, 7)]
    errors = {}
    for offset in (0.0, 0.030):
        p = params.replace(sync=params_from_dict({"sync": {"camera_time_offset_s": offset}}, ROOT).sync)
        samples = process_recording(miscalibrated, p, robot).samples
        m = samples.merge(truth, on="stamp_ns", suffixes=("", "_truth"))
        ok = m["status"] != "no_joint_state"
        true_cols = [c for c in truth.columns if c.startswith("encoder_joint_")] or [f"{c}_truth" for c in cols]
        err = np.abs(m.loc[ok, cols].to_numpy() - m.loc[ok, true_cols].to_numpy()).max(axis=1)
        errors[offset] = float(np.percentile(err, 99))
    assert errors[0.030] < errors[0.0] / 3, errors
