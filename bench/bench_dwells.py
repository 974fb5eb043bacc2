"""Dwell averaging on simulated sessions: python bench/bench_dwells.py [--seeds N] [--duration S] [--calibrate].

Per seed (a rendered session: 640x480, Gaussian encoder noise of 0.5 mrad before the 12-bit quantisation), through
the product's own path (process_recording, the split stage, pipeline.split.dwells.average_dwells), prints:

- the camera-derived LED position of one accepted dwell frame against the true LED, and the ok dwells' averaged
  position against the true LED averaged over the same frames (median, mm), and their ratio;
- the same for the joints against the encoder signal (median, mrad);
- ok dwells, frames used per dwell and the spread (median, mm).

``--calibrate`` also fits the calibration (pipeline.stages.calibrate.fit_calibration, the stage's own code) on a
miscalibrated session per seed (30 ms clock offset, /tf_static 4 mm and 0.5 deg off) with and without
``dwells.calibrate_weights`` and prints, for both, the calibrated model's LED (arm and camera) against the true
LED in the camera (median over the frames with the LED in view, mm), the clock offset's error (ms) and the
held-out residual median (mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # calibration_synthetic, a test helper

from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS  # noqa: E402
from pipeline.params import first_pass_params, load_params  # noqa: E402
from pipeline.run.recording import process_recording  # noqa: E402
from pipeline.simulate import SimConfig, simulate_session  # noqa: E402
from pipeline.simulate.effects import SceneEffects  # noqa: E402
from pipeline.split.dwells import average_dwells  # noqa: E402
from pipeline.split.trajectories import segment_trajectories  # noqa: E402
from pipeline.stages.split import split_stage  # noqa: E402

TRUE_LED = ["led_world_x", "led_world_y", "led_world_z"]
ENCODER = [f"encoder_joint_{i}" for i in range(1, 7)]


def averaging(folder: Path, seed: int, duration: float, params) -> dict[str, float]:
    config = SimConfig(duration_s=duration, seed=seed, effects=SceneEffects(encoder_noise_rad=0.0005))
    res = simulate_session(folder / f"avg_{seed}.mcap", config)
    frame = split_stage(process_recording(res.recording, params, params.load_robot()).samples, params.split)
    truth = pd.read_parquet(res.truth)
    dwells = average_dwells(frame, params.split, params.dwells).to_pandas()
    _, dwell = segment_trajectories(frame, params.split)
    samples = frame.to_pandas()
    merged = samples.assign(dwell=np.asarray(dwell)).merge(truth, on="stamp_ns", suffixes=("", "_true"))
    frames = merged[(merged["status"] == "accepted") & merged["dwell"]]
    ok = dwells[dwells["status"] == "ok"].set_index("trajectory_id")
    by = frames.groupby(frames["trajectory_id"].astype("int64"))
    one_led = np.linalg.norm(frames[list(CAMERA_COLUMNS)].to_numpy() - frames[TRUE_LED].to_numpy(), axis=1)
    avg_led = np.linalg.norm(ok[list(CAMERA_COLUMNS)].to_numpy() - by[TRUE_LED].mean().loc[ok.index].to_numpy(), axis=1)
    one_q = np.abs(frames[list(JOINT_COLUMNS)].to_numpy() - frames[ENCODER].to_numpy())
    avg_q = np.abs(ok[list(JOINT_COLUMNS)].to_numpy() - by[ENCODER].mean().loc[ok.index].to_numpy())
    return {
        "ok_dwells": len(ok),
        "dwells": len(dwells),
        "frames_used": float(ok["frames_used"].median()) if len(ok) else float("nan"),
        "spread_mm": float(ok["spread_m"].median() * 1e3) if len(ok) else float("nan"),
        "led_one_mm": float(np.median(one_led) * 1e3),
        "led_avg_mm": float(np.median(avg_led) * 1e3) if len(ok) else float("nan"),
        "q_one_mrad": float(np.median(one_q) * 1e3),
        "q_avg_mrad": float(np.median(avg_q) * 1e3) if len(ok) else float("nan"),
    }


def calibration(folder: Path, seed: int, duration: float, params) -> dict[str, float]:
    from calibration_synthetic import led_in_camera

    from pipeline.geometry.transforms import invert_transform, optical2link_transform, transform_from_xyz_rpy
    from pipeline.stages.calibrate import fit_calibration, input_from_result

    config = SimConfig(
        duration_s=duration,
        seed=seed,
        width=320,
        height=240,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
    )
    res = simulate_session(folder / f"cal_{seed}.mcap", config)
    truth = pd.read_parquet(res.truth)
    robot = params.load_robot()
    result = process_recording(res.recording, first_pass_params(params), robot)
    row = truth.iloc[0]
    true_link = transform_from_xyz_rpy(
        [row["camera_link_x"], row["camera_link_y"], row["camera_link_z"]],
        [row["camera_link_roll"], row["camera_link_pitch"], row["camera_link_yaw"]],
    )
    # the true LED in the true optical frame: what the calibrated model must predict in its own optical frame
    # (gauge-free: the camera pose and the arm's base are only known relative to each other)
    w2o = invert_transform(true_link @ optical2link_transform())
    led_true = truth[TRUE_LED].to_numpy() @ w2o[:3, :3].T + w2o[:3, 3]
    seen = truth["led_visible"].to_numpy(bool)
    out = {}
    for label, on in (("frames", False), ("weighted", True)):
        p = params.replace(dwells=dataclasses.replace(params.dwells, calibrate_weights=on))
        cal = fit_calibration([input_from_result(result)], p, robot)
        joints = result.joints
        model = led_in_camera(cal, result.recording, truth["stamp_ns"].to_numpy(), joints.stamp_ns, joints.positions)
        err = np.linalg.norm(model - led_true, axis=1)[seen]
        out[f"{label}_model_vs_true_led_mm"] = float(np.nanmedian(err) * 1e3)
        out[f"{label}_offset_error_ms"] = float(abs(next(iter(cal.camera_time_offset_s.values())) - 0.030) * 1e3)
        out[f"{label}_holdout_mm"] = float(cal.holdout.get("after", {}).get("distance_mm", {}).get("median", np.nan))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=24.0)
    ap.add_argument("--calibrate", action="store_true")
    args = ap.parse_args()
    params = load_params(ROOT / "params.yaml")
    rows, cal_rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench_dwells_") as tmp:
        for seed in range(11, 11 + args.seeds):
            rows.append({"seed": seed, **averaging(Path(tmp), seed, args.duration, params)})
            print(rows[-1], flush=True)
            if args.calibrate:
                cal_rows.append({"seed": seed, **calibration(Path(tmp), seed, 12.0, params)})
                print(cal_rows[-1], flush=True)
    table = pd.DataFrame(rows)
    table["led_ratio"] = table["led_one_mm"] / table["led_avg_mm"]
    table["q_ratio"] = table["q_one_mrad"] / table["q_avg_mrad"]
    pd.set_option("display.width", 200)
    print(table.round(4).to_string(index=False))
    print("median over seeds:", table.median(numeric_only=True).round(4).to_dict())
    if cal_rows:
        cal = pd.DataFrame(cal_rows)
        print(cal.round(4).to_string(index=False))
        print("median over seeds:", cal.median(numeric_only=True).round(4).to_dict())


if __name__ == "__main__":
    main()
