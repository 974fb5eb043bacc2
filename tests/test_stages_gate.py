"""Stage gate: each frame's status follows the CONTRACT's precedence from its own columns, RMSE is the
CONTRACT's formula, and the statuses agree with the simulator's truth."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.io.tables import load_schema
from pipeline.params import allow_rmse_m
from pipeline.stages.gate import gate_stage
from pipeline.stages.ingest import ingest_stage
from pipeline.stages.locate import locate_stage
from pipeline.stages.sync import sync_stage


def test_gate_statuses_follow_the_contract_and_the_truth(small_session, repo_params):
    p, robot = repo_params, repo_params.load_robot()
    ing = ingest_stage(small_session, p, robot)
    synced = sync_stage(ing, p.sync)
    located = locate_stage(ing, p.depth, p.camera, detect=p.detect)
    samples = gate_stage(ing, synced, located, robot, p.gate, p.camera.world_frame)
    assert list(samples.columns) == load_schema("samples").names and len(samples) == len(ing.frames)
    fk = samples[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy()
    cam = samples[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy()
    rmse = np.sqrt(((fk - cam) ** 2).sum(axis=1) / 3)
    assert np.allclose(samples["rmse"], rmse, equal_nan=True, rtol=0, atol=1e-15)
    expected = np.select(
        [
            ~located.table["led_found"].to_numpy(bool),
            ~located.table["depth_ok"].to_numpy(bool),
            ~synced.table["joints_ok"].to_numpy(bool),
            cam[:, 0] > p.gate.x_range,
            ~(rmse <= allow_rmse_m(p.gate)),  # auto: 25 mm before a calibration exists
        ],
        ["led_not_found", "depth_invalid", "no_joint_state", "x_out_of_range", "rmse_above_gate"],
        "accepted",
    )
    assert (samples["status"].to_numpy() == expected).all()
    truth = pd.read_parquet(small_session.with_suffix(".truth.parquet"))
    m = samples.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    clear = ~m["near_gate"].to_numpy(bool) if "near_gate" in m else np.ones(len(m), bool)
    agree = (m["status"] == m["expected_status"]).to_numpy()[clear]
    assert agree.mean() >= 0.98  # measured 1.0 on this session
