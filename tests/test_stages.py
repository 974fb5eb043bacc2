"""The stage layer end to end on simulated sessions: the locate stage says where the camera pose came from,
sync applies the camera time offset, and `armpipe run` with the calibration switches fits and applies a
calibration (camera clock 30 ms late, /tf_static a few mm and half a degree off) against the simulator's truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.orchestrate import process_recording, run_batch
from pipeline.params import load_params, params_from_dict
from pipeline.simulate import SimConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def params():
    return load_params(ROOT / "params.yaml")


@pytest.fixture(scope="module")
def no_tf_static(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("stages") / "no_tf.mcap"
    simulate_session(out, SimConfig(duration_s=3.0, seed=5, width=320, height=240, write_tf_static=False))
    return out


@pytest.fixture(scope="module")
def miscalibrated(tmp_path_factory) -> Path:
    """Camera stamps 30 ms after sense time and a /tf_static 4 mm and 0.5 degree off the true pose."""
    out = tmp_path_factory.mktemp("stages") / "miscalibrated.mcap"
    config = SimConfig(
        duration_s=12.0,
        seed=11,
        width=320,
        height=240,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
    )
    simulate_session(out, config)
    return out


def test_locate_says_when_the_camera_pose_came_from_params(no_tf_static, params):
    robot = params.load_robot()
    result = process_recording(no_tf_static, params, robot)
    assert result.summary["camera"]["source"] == "params"
    assert any("no /tf_static" in p for p in result.summary["problems"])
    explicit = params.replace(camera=params_from_dict({"camera": {"source": "params"}}, ROOT).camera)
    quiet = process_recording(no_tf_static, explicit, robot)
    assert not any("camera pose" in p for p in quiet.summary["problems"])
    assert quiet.samples["depth_3D_x"].equals(result.samples["depth_3D_x"])  # the same pose either way


def _truth(path: Path) -> pd.DataFrame:
    return pd.read_parquet(path.with_suffix(".truth.parquet"))


def test_sync_takes_joints_at_the_stamp_minus_the_camera_time_offset(miscalibrated, params):
    robot = params.load_robot()
    truth = _truth(miscalibrated)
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


def test_run_with_calibration_switches_fits_and_applies_a_calibration(miscalibrated, params, tmp_path):
    p = params_from_dict(
        {
            "camera": {"source": "calibrated"},
            "sync": {"camera_time_offset_s": "calibrated"},
            "calibrate": {"enabled": True},
        },
        ROOT,
    )
    outcome = run_batch([miscalibrated], p, tmp_path / "out", skip_train=True)
    cal = json.loads((tmp_path / "out" / "calibration" / "calibration.json").read_text())
    offset = cal["camera_time_offset_s"][miscalibrated.stem]
    # measured end to end on this 12 s rendered session: 37-38 ms (the synthetic-observation tests of
    # tests/test_calibrate.py hold 1 ms); asserted at about twice that error
    assert abs(offset - 0.030) < 0.016, offset
    rec = outcome.summary["recordings"][miscalibrated.stem]
    assert rec["camera"]["source"] == "calibrated"
    assert rec["calibration_applied"]["camera_time_offset_s"] == pytest.approx(offset)
    nominal = run_batch([miscalibrated], params, tmp_path / "nominal", skip_train=True)
    base = nominal.summary["recordings"][miscalibrated.stem]["rmse_accepted_mm"]["median"]
    assert rec["rmse_accepted_mm"]["median"] < base, (rec["rmse_accepted_mm"], base)
    assert (tmp_path / "out" / "calibration" / "robot.yaml").is_file()
