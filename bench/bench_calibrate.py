"""Issue 11's targets on simulated sessions (several seeds): python bench/bench_calibrate.py [--seeds N] [--ik].

``--physics`` instead prints the time offset's error when the arm does not do what its encoders report (the
simulator's default physics: servo lag, per-dwell servo wiggle, ringing, gravity sag), each alone and all
together, over ``--seeds`` one-recording fits of ``--duration`` s (perturbed arm, everything fitted).

Observations come from the simulator's motion and kinematics (calibration_synthetic: no rendering):
a true 30 ms camera clock offset, a /tf_static 4 mm / 0.5 deg off the true camera, 12-bit encoders, depth
noise (0.3 mm lateral, 1 mm along the optical axis) and 10 % wrong detections (2-20 cm off). Prints every
figure against its target; ``--ik`` also trains a small IK network on synthetic splits and scores ik.onnx
(network + the multi-start refinement of pipeline.learning.ik_refine) over the reachable workspace
(bench/bench_ik.py gives the before/after table with onnxruntime times).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # calibration_synthetic, a test helper

from calibration_synthetic import (  # noqa: E402
    holdout_truth_errors_mm,
    joints_at_stamps,
    nominal_truth_errors_mm,
    scaled_errors,
    synthetic_session,
)

from pipeline.calibration.fit import CalibrateParams, calibrate  # noqa: E402
from pipeline.geometry.robot import load_robot  # noqa: E402

TRUE_OFFSET_S = 0.030


def line(name: str, value: float, target: str, ok: bool) -> None:
    print(f"  {name:<58} {value:>10.4f}   target {target:<10} {'ok' if ok else 'MISSED'}")


def rotation_deg(a, b) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def run_seed(robot, seed: int, duration_s: float) -> dict:
    out: dict = {}
    nominal = [
        synthetic_session(robot, recording=f"n{k}", seed=1000 * seed + k, duration_s=duration_s, outlier_fraction=0.1)
        for k in range(2)
    ]
    cal = calibrate([s.observations for s in nominal], robot, CalibrateParams(fit=("camera", "time_offset")))
    true = nominal[0].camera_link2world_true
    out["extrinsic_mm"] = float(np.linalg.norm(cal.camera_link2world[:3, 3] - true[:3, 3]) * 1000)
    out["extrinsic_deg"] = rotation_deg(cal.camera_link2world, true)
    offsets = [abs(cal.camera_time_offset_s[s.observations.recording] - TRUE_OFFSET_S) * 1000 for s in nominal]
    joint_err = []
    for s in nominal:
        o = s.observations
        q = joints_at_stamps(o.frame_stamp_ns, o.joint_stamp_ns, o.joints, cal.camera_time_offset_s[o.recording])
        ok = np.isfinite(q).all(axis=1)
        joint_err.append(np.abs(q[ok] - s.encoder_at_sense[ok]).max(axis=1))
        q0 = joints_at_stamps(o.frame_stamp_ns, o.joint_stamp_ns, o.joints, 0.0)
        ok0 = np.isfinite(q0).all(axis=1)
        out.setdefault("joint_err_uncorrected", []).append(np.abs(q0[ok0] - s.encoder_at_sense[ok0]).max(axis=1))
    out["joint_err"] = np.concatenate(joint_err)
    out["joint_err_uncorrected"] = np.concatenate(out["joint_err_uncorrected"])

    perturbed = [
        synthetic_session(
            robot,
            recording=f"p{k}",
            seed=1000 * seed + 10 + k,
            duration_s=duration_s,
            outlier_fraction=0.1,
            arm_errors=scaled_errors(1.0),
            arm_seed=3 + seed,
        )
        for k in range(2)
    ]
    out["nominal_mm"] = nominal_truth_errors_mm(robot, perturbed)
    cal_p = calibrate([s.observations for s in perturbed], robot, CalibrateParams())
    out["holdout_mm"] = holdout_truth_errors_mm(cal_p, perturbed)
    offsets += [abs(cal_p.camera_time_offset_s[s.observations.recording] - TRUE_OFFSET_S) * 1000 for s in perturbed]
    out["offset_ms"] = offsets
    out["holdout_report"] = cal_p.holdout
    out["fixed"] = cal_p.observability["fixed_unobservable"]
    out["combos"] = cal_p.observability["unobservable_combinations"]
    out["cond"] = cal_p.observability["condition_number_fitted"]
    return out


def timing(robot) -> tuple[int, float]:
    sessions = [
        synthetic_session(
            robot, recording=f"t{k}", seed=90 + k, duration_s=115.0, outlier_fraction=0.1, arm_errors=scaled_errors(1.0)
        )
        for k in range(3)
    ]
    frames = sum(int(np.isfinite(s.observations.led_world_m).all(axis=1).sum()) for s in sessions)
    start = time.perf_counter()
    calibrate([s.observations for s in sessions], robot, CalibrateParams())
    return frames, time.perf_counter() - start


def ik_figures(robot, epochs: int) -> tuple[np.ndarray, np.ndarray]:
    from pipeline.geometry.kinematics import forward_pose
    from pipeline.learning.onnx_export import run_onnx
    from pipeline.learning.synth import write_synth_splits
    from pipeline.learning.train import train_models
    from pipeline.params import params_from_dict

    with tempfile.TemporaryDirectory() as tmp:
        write_synth_splits(Path(tmp) / "splits", robot, 6000, 600, 600, seed=5)
        train = {
            "epochs": epochs,
            "ik_epochs": epochs,
            "hidden": [128, 128],
            "ik_hidden": [128, 128],
            "synth_samples": 0,
            "batch_size": 128,
        }
        params = params_from_dict({"train": train}, base_dir=ROOT)
        train_models(Path(tmp) / "splits", params, Path(tmp) / "models", device="cpu")
        q = np.random.default_rng(11).uniform(robot.lower, robot.upper, (5000, 6))
        pose = forward_pose(robot, q)
        reached = forward_pose(robot, run_onnx(Path(tmp) / "models" / "ik.onnx", pose))
        err = np.linalg.norm(reached[:, :3] - pose[:, :3], axis=1) * 1000
        behind = pose[:, 0] < robot.base2world[0, 3]
        return err, err[behind]


def sag_mm(robot) -> float:
    """Median LED displacement (mm) from the simulator's default gravity sag, over random joints in limits."""
    from pipeline.geometry.kinematics import tool2world
    from pipeline.simulate.motion import gravity_sag
    from pipeline.simulate.session import SimConfig

    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (5000, 6))
    sag = gravity_sag(robot, q, np.asarray(SimConfig().sag_rad_per_m))
    moved = tool2world(robot, q + sag)[:, :3, 3] - tool2world(robot, q)[:, :3, 3]
    return float(np.median(np.linalg.norm(moved, axis=1)) * 1000)


def physics_table(robot, seeds: int, duration_s: float) -> None:
    """Offset error (ms) per unmodelled arm effect: what the simulator's default sessions carry."""
    import dataclasses

    from calibration_synthetic import CLEAN_MOTION

    from pipeline.simulate.motion import MotionConfig
    from pipeline.simulate.session import SimConfig

    sag = SimConfig().sag_rad_per_m
    default = MotionConfig()
    cases = {
        "clean (encoders = arm)": {},
        f"servo lag {default.servo_lag_s * 1000:g} ms": {
            "motion": dataclasses.replace(CLEAN_MOTION, servo_lag_s=default.servo_lag_s)
        },
        f"servo wiggle {default.wiggle_rad * 1000:g} mrad": {
            "motion": dataclasses.replace(CLEAN_MOTION, wiggle_rad=default.wiggle_rad)
        },
        "ringing": {"motion": dataclasses.replace(CLEAN_MOTION, ring_fraction=default.ring_fraction)},
        "gravity sag": {"sag_rad_per_m": sag},
        "all (simulator default)": {
            "motion": dataclasses.replace(default, pool_size=CLEAN_MOTION.pool_size),
            "sag_rad_per_m": sag,
        },
    }
    print(f"time offset error (ms) vs the true 30 ms, {seeds} seeds x 1 recording x {duration_s:.0f} s, all fitted")
    for label, change in cases.items():
        err = []
        for seed in range(seeds):
            ses = synthetic_session(
                robot, recording="r", seed=100 + seed, duration_s=duration_s, arm_errors=scaled_errors(1.0), **change
            )
            cal = calibrate([ses.observations], robot, CalibrateParams())
            err.append((cal.camera_time_offset_s["r"] - TRUE_OFFSET_S) * 1000.0)
        e = np.array(err)
        print(f"  {label:<26} mean {e.mean():+6.2f}  std {e.std(ddof=1):5.2f}  worst {np.abs(e).max():5.2f}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=40.0, help="seconds per simulated recording")
    parser.add_argument("--ik", action="store_true", help="also train a small IK net and score ik.onnx")
    parser.add_argument("--ik-epochs", type=int, default=40)
    parser.add_argument("--physics", action="store_true", help="offset error per unmodelled arm effect only")
    args = parser.parse_args()
    robot = load_robot(ROOT / "robots" / "hex7bot_left.yaml")
    if args.physics:
        physics_table(robot, args.seeds, args.duration)
        return
    results = [run_seed(robot, seed, args.duration) for seed in range(args.seeds)]
    print(f"issue 11 targets, {args.seeds} seeds x 2 recordings x {args.duration:.0f} s per case (30 Hz)")
    offs = np.concatenate([r["offset_ms"] for r in results])
    line("time offset |error| (ms), worst recording", float(offs.max()), "<= 1", offs.max() <= 1.0)
    je = np.concatenate([r["joint_err"] for r in results])
    je0 = np.concatenate([r["joint_err_uncorrected"] for r in results])
    line(
        "joints at the sense time, p99 |error| (rad), offset applied",
        float(np.percentile(je, 99)),
        "<= 2e-3",
        np.percentile(je, 99) <= 2e-3,
    )
    line("  (same without the offset)", float(np.percentile(je0, 99)), "-", True)
    ext_mm = max(r["extrinsic_mm"] for r in results)
    ext_deg = max(r["extrinsic_deg"] for r in results)
    line("extrinsics, nominal arm, worst seed: position (mm)", ext_mm, "<= 1", ext_mm <= 1.0)
    line("extrinsics, nominal arm, worst seed: rotation (deg)", ext_deg, "<= 0.05", ext_deg <= 0.05)
    nom = np.concatenate([r["nominal_mm"] for r in results])
    print(
        f"  perturbed arm: nominal model vs true LED, median {np.median(nom):.1f} mm, per seed "
        + ", ".join(f"{np.median(r['nominal_mm']):.1f}" for r in results)
        + " mm"
    )
    med = max(float(np.median(r["holdout_mm"])) for r in results)
    p95 = max(float(np.percentile(r["holdout_mm"], 95)) for r in results)
    line("perturbed + 10% outliers: held-out |pred - true LED| median (mm)", med, "<= 1", med <= 1.0)
    line("perturbed + 10% outliers: held-out |pred - true LED| p95 (mm)", p95, "<= 2.5", p95 <= 2.5)
    rep = results[0]["holdout_report"]
    print(
        f"  report's held-out figures (seed 0, vs measurements): before median "
        f"{rep['before']['distance_mm']['median']:.2f} mm, after {rep['after']['distance_mm']['median']:.2f} mm,"
        f" inliers {rep['inlier_fraction']:.3f}"
    )
    gate_p95 = [r["holdout_report"]["after_inliers"]["gate_rmse_mm"]["p95"] for r in results]
    print(
        "  held-out gate RMSE p95 after calibration, inliers (mm, per seed): " + ", ".join(f"{v:.2f}" for v in gate_p95)
    )
    print(f"  gravity sag (simulator default) moves the LED by {sag_mm(robot):.1f} mm median over the joint box")
    print(f"  fixed as unobservable (seed 0): {', '.join(sorted(results[0]['fixed']))}")
    print("  condition number of the fitted parameters: " + ", ".join(f"{r['cond']:.0f}" for r in results))
    frames, seconds = timing(robot)
    line(f"calibration time for {frames} frames (s)", seconds, "<= 30", seconds <= 30.0)
    if args.ik:
        err, behind = ik_figures(robot, args.ik_epochs)
        line("IK: FK(IK(pose)) median over the joint box (mm)", float(np.median(err)), "<= 0.1", np.median(err) <= 0.1)
        line(
            "IK: FK(IK(pose)) p95 over the joint box (mm)",
            float(np.percentile(err, 95)),
            "<= 1",
            np.percentile(err, 95) <= 1.0,
        )
        line("IK: p95 behind the base (mm)", float(np.percentile(behind, 95)), "-", True)


if __name__ == "__main__":
    main()
