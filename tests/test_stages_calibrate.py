"""Stage calibrate: `armpipe run` with the calibration switches fits a calibration (camera clock 30 ms late,
/tf_static a few mm and half a degree off) and re-gates with it, against the simulator's truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.orchestrate import run_batch
from pipeline.params import params_from_dict

ROOT = Path(__file__).resolve().parents[1]


def test_run_with_calibration_switches_fits_and_applies_a_calibration(miscalibrated, repo_params, tmp_path):
    params = repo_params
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
