"""End-to-end calibration on rendered simulated recordings: python bench/e2e_calibrate.py [OUT_DIR].

Two 30 s MCAP sessions (perturbed physical arm without sag or servo wiggle, a 30 ms camera clock offset, a
/tf_static 4 mm / 0.5 deg off) go through ingest, sync and locate (pipeline.orchestrate.calibrate_recordings)
and the calibration; prints the offsets, the camera pose error and the held-out residuals before and after.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from pipeline.orchestrate import calibrate_recordings
    from pipeline.params import load_params
    from pipeline.schema import read_parquet
    from pipeline.simulate.motion import MotionConfig
    from pipeline.simulate.session import SimConfig, simulate_session

    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="e2e_calibrate_"))
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    recordings = []
    for k in range(2):
        config = SimConfig(
            duration_s=30.0,
            seed=40 + k,
            camera_time_offset_s=0.030,
            tf_static_error_xyz=(0.003, -0.002, 0.003),
            tf_static_error_rpy=(0.004, -0.006, 0.005),
            sag_rad_per_m=(0.0,) * 6,
            motion=MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0),
        )
        path = out / f"rec{k}.mcap"
        if not path.exists():
            simulate_session(path, config)
        recordings.append(path)
    folder = calibrate_recordings(recordings, load_params(ROOT / "params.yaml"), out / "run")
    cal = json.loads((folder / "calibration.json").read_text())
    truth = read_parquet(out / "rec0.truth.parquet")
    true_xyz = truth[["camera_link_x", "camera_link_y", "camera_link_z"]].iloc[0].to_numpy()
    print(f"{time.perf_counter() - start:.0f} s; calibration in {folder}")
    print("camera time offsets (true 0.030 s):", cal["camera_time_offset_s"])
    print(
        "camera_link xyz - truth (mm; the arm's base error is absorbed here):",
        np.round((np.array(cal["world_to_camera_link"]["xyz"]) - true_xyz) * 1000, 2),
    )
    hold = cal["holdout"]
    print(
        f"held-out frames {cal['fit']['frames_held_out']}: distance median / p95 before "
        f"{hold['before']['distance_mm']['median']:.2f} / {hold['before']['distance_mm']['p95']:.2f} mm, after "
        f"{hold['after_inliers']['distance_mm']['median']:.2f} / {hold['after_inliers']['distance_mm']['p95']:.2f} mm"
    )


if __name__ == "__main__":
    main()
