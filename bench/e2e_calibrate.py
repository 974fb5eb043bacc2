"""End-to-end calibration on rendered simulated recordings: python bench/e2e_calibrate.py [OUT_DIR] [--statuses].

Two 30 s MCAP sessions (perturbed physical arm without sag or servo wiggle, a 30 ms camera clock offset, a
/tf_static 4 mm / 0.5 deg off) go through ingest, sync and locate (pipeline.orchestrate.calibrate_recordings)
and the calibration; prints the offsets, the camera pose error and the held-out residuals before and after.
``--statuses`` also runs ``armpipe run --skip-train`` with ``sync.camera_time_offset_s`` 0 and ``calibrated``
(``gate.model: nominal``, camera from /tf_static) and scores statuses (recall per reason, accepted precision,
frames not near the gate) and joints (p99 against the encoder signal at the sense time) against the truth.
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

    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    out = Path(args[0]) if args else Path(tempfile.mkdtemp(prefix="e2e_calibrate_"))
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

    if "--statuses" in sys.argv:
        for offset in (0.0, "calibrated"):
            status_figures(out, recordings, offset)


def status_figures(out: Path, recordings: list[Path], offset: float | str) -> None:
    import subprocess

    import yaml

    from pipeline.schema import STATUSES, read_parquet

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["robot"] = str(ROOT / params["robot"])
    params["calibrate"]["enabled"] = True
    params["sync"]["camera_time_offset_s"] = offset
    params_path = out / f"params_{offset}.yaml"
    params_path.write_text(yaml.safe_dump(params))
    run = out / f"run_offset_{offset}"
    command = [sys.executable, "-m", "pipeline.cli", "run", *map(str, recordings), "--params", str(params_path)]
    subprocess.run([*command, "--out", str(run), "--skip-train"], check=True, capture_output=True, cwd=ROOT)
    samples = read_parquet(run / "samples.parquet")
    encoder = [f"encoder_joint_{i}" for i in range(1, 7)]
    print(f"sync.camera_time_offset_s: {offset}")
    for path in recordings:
        truth = read_parquet(out / f"{path.stem}.truth.parquet")
        m = samples[samples["recording"] == path.stem].merge(
            truth[["stamp_ns", "expected_status", "near_gate", *encoder]], on="stamp_ns"
        )
        far = ~m["near_gate"].astype(bool)
        recall = {
            s: float((m["status"][(m["expected_status"] == s) & far] == s).mean())
            for s in STATUSES
            if ((m["expected_status"] == s) & far).any()
        }
        accepted = (m["status"] == "accepted") & far
        precision = float((m["expected_status"][accepted] == "accepted").mean()) if accepted.any() else float("nan")
        q = m[[f"joint_{i}" for i in range(1, 7)]].to_numpy(dtype=float)
        ok = np.isfinite(q).all(axis=1)
        p99 = np.percentile(np.abs(q[ok] - m[encoder].to_numpy(dtype=float)[ok]).max(axis=1), 99)
        print(
            f"  {path.stem}: recall "
            + ", ".join(f"{k} {v:.3f}" for k, v in recall.items())
            + f"; accepted precision {precision:.3f}; joints p99 {p99:.5f} rad"
        )


if __name__ == "__main__":
    main()
