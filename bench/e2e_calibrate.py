"""End-to-end calibration on rendered simulated recordings, and on the bundled sample.

    python bench/e2e_calibrate.py [OUT_DIR] [--seeds N] [--duration S] [--small] [--motion clean|default]
                                  [--wiggle RAD] [--fmt FMT] [--statuses] [--factors] [--wrong]
    python bench/e2e_calibrate.py [OUT_DIR] --sample

``--sample``: ``armpipe run recordings/ --params params.yaml --skip-train`` (the project's params: calibrated
references and the automatic gate by default) against the sample's truth: accepted frames against every frame
with an LED, valid depth and joints, the accepted RMSE, the labels (FK) against the camera-measured LED, the
gate ``auto`` chose, what the calibration used, and the calibrate stage's seconds.

``--wrong``: with a params file naming only the CONTRACT's keys (no gate.allow_rmse: the defaults decide), wrong
detections 5-20 mm off are injected into 5 % of each session's usable frames after the first pass; prints the
precision and recall of ``accepted`` against the truth (frames whose detection, depth and joints are right) and
how many wrong detections were accepted, with the automatic gate's value. ``--contract-allow-rmse``: the
params file names the CONTRACT's ``gate.allow_rmse: 0.025`` too (a number is used as it is: a 25 mm gate).

``--seeds N`` sessions (seeds 40, 41, ...; default 2) of ``--duration`` s (default 30; ``--small``: 320x240
instead of 640x480; ``--fmt``: mcap or another format of pipeline.simulate), a 30 ms camera clock offset and a
/tf_static 4 mm / 0.5 deg off, go through ingest, sync and locate and the calibration (one fit, one offset per
recording); it prints each recording's offset and its error against the simulator's truth, the camera pose
error and the held-out residuals before and after.

``--motion clean`` (the default) is an arm that does what its encoders report: a perturbed DH, no gravity sag,
no servo wiggle, ringing or lag (the bench's and the target's premise). ``--motion default`` is the simulator's
default physics (tests/conftest.py's ``miscalibrated`` session): 4 ms servo lag the encoders do not see, a
15 mrad per-dwell servo wiggle, ringing and gravity sag; the offset the LED data define is then the clock
offset plus the servo lag, and the wiggle and sag (which no DH can model) add a per-session error.
``--wiggle RAD`` sets that per-dwell servo wiggle (std, rad; 0.015 in the simulator's default physics).

``--factors`` separates the causes of an offset error: the same fit with the pipeline's LED replaced by the
simulator's *true* LED on the same frames (what a perfect detection and depth would give), with the session's
physics as configured and with the servo lag, wiggle, ringing and sag taken out one at a time (same trajectory,
stamps and joint samples); and per session the detected LED (pixels) and the deprojected depth against the
truth, regressed on the LED's velocity (a detection or depth lag would show there as milliseconds).

``--statuses`` also runs ``armpipe run --skip-train`` with ``sync.camera_time_offset_s`` 0 and ``calibrated``
(``gate.model: nominal``, camera from /tf_static) and scores statuses (recall per reason, accepted precision,
frames not near the gate) and joints (p99 against the encoder signal at the sense time) against the truth.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TRUE_OFFSET_S = 0.030
SUFFIX = {"mcap": ".mcap", "mcap-ros1": ".mcap", "bag": ".bag"}  # rosbag2 and rosbag2-mcap: a folder


def _arguments() -> Any:
    import argparse

    parser = argparse.ArgumentParser(description="End-to-end calibration on rendered simulated recordings.")
    parser.add_argument("out", nargs="?", type=Path, help="folder for the sessions and runs (default: a temp dir)")
    parser.add_argument("--seeds", type=int, default=2, help="sessions (seeds 40, 41, ...)")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per session")
    parser.add_argument("--small", action="store_true", help="320x240 instead of 640x480")
    parser.add_argument("--motion", choices=("clean", "default"), default="clean", help="the arm's physics")
    parser.add_argument(
        "--wiggle", type=float, default=None, help="the servos' unreported per-dwell offset, std in rad (default 0.015)"
    )
    parser.add_argument("--fmt", default="mcap", help="recording format (pipeline.simulate: mcap, bag, rosbag2, ...)")
    parser.add_argument("--factors", action="store_true", help="offsets from the true LED; detection/depth lag")
    parser.add_argument("--statuses", action="store_true", help="statuses and joints against the truth")
    parser.add_argument("--sample", action="store_true", help="the bundled sample with the project's params.yaml")
    parser.add_argument("--wrong", action="store_true", help="CONTRACT-only params, injected wrong detections")
    parser.add_argument(
        "--contract-allow-rmse", action="store_true", help="--wrong's params file names gate.allow_rmse: 0.025 too"
    )
    return parser.parse_args()


def session_config(
    seed: int, duration_s: float, small: bool, motion: str, fmt: str = "mcap", wiggle_rad: float | None = None
) -> Any:
    from pipeline.simulate.motion import MotionConfig
    from pipeline.simulate.session import SimConfig

    physics: dict[str, Any] = {}
    if motion == "clean":
        physics = {
            "sag_rad_per_m": (0.0,) * 6,
            "motion": MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0),
        }
    if wiggle_rad is not None:  # the servos sit this far (std, per dwell) off their readings
        base = physics.get("motion", MotionConfig())
        physics["motion"] = dataclasses.replace(base, wiggle_rad=wiggle_rad)
    size = {"width": 320, "height": 240} if small else {}
    return SimConfig(
        duration_s=duration_s,
        seed=seed,
        fmt=fmt,
        camera_time_offset_s=TRUE_OFFSET_S,
        tf_static_error_xyz=(0.003, -0.002, 0.003),
        tf_static_error_rpy=(0.004, -0.006, 0.005),
        **size,
        **physics,
    )


def main() -> None:
    from pipeline.calibration.fit import write_calibration
    from pipeline.io.tables import read_dataframe
    from pipeline.params import first_pass_params, load_params
    from pipeline.run.chain import process_batch
    from pipeline.simulate.session import simulate_session
    from pipeline.stages.calibrate import calibrate_stage

    args = _arguments()
    out = args.out or Path(tempfile.mkdtemp(prefix="e2e_calibrate_"))
    out.mkdir(parents=True, exist_ok=True)
    if args.sample:
        sample_figures(out)
        return
    n_seeds, duration_s, motion, small = args.seeds, args.duration, args.motion, args.small
    start = time.perf_counter()
    configs, recordings = [], []
    for k in range(n_seeds):
        config = session_config(40 + k, duration_s, small, motion, args.fmt, args.wiggle)
        tag = f"{motion}_{duration_s:g}s{'_small' if small else ''}{'' if args.fmt == 'mcap' else '_' + args.fmt}"
        tag += "" if args.wiggle is None else f"_wiggle{args.wiggle:g}"
        path = out / f"rec{k}_{tag}{SUFFIX.get(args.fmt, '')}"
        if not path.exists():
            simulate_session(path, config)
        configs.append(config)
        recordings.append(path)
    params = load_params(ROOT / "params.yaml")
    robot = params.load_robot()
    results = process_batch(recordings, first_pass_params(params), robot)
    cal = calibrate_stage(results, params, robot)
    folder = write_calibration(cal, out / f"run_{recordings[0].stem.split('_', 1)[1]}")
    data = json.loads((folder / "calibration.json").read_text())
    truth = read_dataframe(recordings[0].with_name(recordings[0].stem + ".truth.parquet"))
    true_xyz = truth[["camera_link_x", "camera_link_y", "camera_link_z"]].iloc[0].to_numpy()
    print(f"{time.perf_counter() - start:.0f} s; {n_seeds} x {duration_s:g} s, motion {motion}; in {folder}")
    lag_ms = configs[0].motion.servo_lag_s * 1000.0
    errors = []
    for path in recordings:
        offset_ms = data["camera_time_offset_s"][path.stem] * 1000.0
        errors.append(offset_ms - TRUE_OFFSET_S * 1000.0)
        std_ms = next(p["std"] for p in data["parameters"] if p["name"] == f"time_offset.{path.stem}") * 1000.0
        moving = data["time_offset_curves"][path.stem]["moving_frames"]
        print(
            f"  {path.stem}: offset {offset_ms:.2f} ms (std {std_ms:.2f}), error {errors[-1]:+.2f} ms against the "
            f"true {TRUE_OFFSET_S * 1000:.0f} ms"
            + (f", {errors[-1] - lag_ms:+.2f} ms against clock + servo lag {lag_ms:g} ms" if lag_ms else "")
            + f"; {moving} moving frames"
        )
    print(f"  worst |offset error|: {max(abs(e) for e in errors):.2f} ms (target <= 1 ms)")
    print(
        "camera_link xyz - truth (mm; the arm's base error is absorbed here):",
        np.round((np.array(data["world_to_camera_link"]["xyz"]) - true_xyz) * 1000, 2),
    )
    hold = data["holdout"]
    print(
        f"held-out frames {data['fit']['frames_held_out']}: distance median / p95 before "
        f"{hold['before']['distance_mm']['median']:.2f} / {hold['before']['distance_mm']['p95']:.2f} mm, after "
        f"{hold['after_inliers']['distance_mm']['median']:.2f} / {hold['after_inliers']['distance_mm']['p95']:.2f} mm"
    )
    if args.factors:
        truth_led_factors(configs, results, params, robot)
        for path, result in zip(recordings, results, strict=True):
            detection_lag(path, result)
    if args.statuses:
        for offset in (0.0, "calibrated"):
            status_figures(out, recordings, offset)
    if args.wrong:
        wrong_detection_figures(out, recordings, args.contract_allow_rmse)


# ------------------------------------------------------------------------------------------- causes


def truth_led_factors(configs: list[Any], results: list[Any], params: Any, robot: Any) -> None:
    """Offsets calibrated with the pipeline's LED replaced by the simulator's true LED, on the same frames
    (same statuses, trajectories, /tf_static pose and joint samples), first with the session's physics and
    then with its servo lag, wiggle, ringing and sag taken out one at a time (same trajectory and stamps)."""
    import pandas as pd

    from pipeline.calibration.fit import calibrate, observations_from_samples
    from pipeline.geometry.transforms import apply_transform
    from pipeline.simulate.motion import PhysicalArm
    from pipeline.simulate.session import plan_session

    samples = pd.concat([as_dataframe(r.samples) for r in results], ignore_index=True)
    streams = {r.recording: (r.joints.stamp_ns, r.joints.positions) for r in results}
    poses = {r.recording: np.asarray(r.summary.camera.optical2world, dtype=np.float64) for r in results}
    observed = observations_from_samples(samples, streams, poses, params.split)
    plans = {o.recording: plan_session(c, recording=o.recording) for o, c in zip(observed, configs, strict=True)}
    m = configs[0].motion
    variants: dict[str, dict[str, Any]] = {"as configured": {}}
    if m.servo_lag_s:
        variants["no servo lag"] = {"servo_lag_s": 0.0}
    if m.wiggle_rad:
        variants["no servo wiggle"] = {"wiggle": False}
    if m.ring_fraction:
        variants["no ringing"] = {"ring_fraction": 0.0}
    if any(configs[0].sag_rad_per_m):
        variants["no gravity sag"] = {"sag": False}
    if len(variants) > 1:
        variants["none of them"] = {"servo_lag_s": 0.0, "wiggle": False, "ring_fraction": 0.0, "sag": False}

    def true_led(o: Any, change: dict[str, Any]) -> Any:
        plan = plans[o.recording]
        trajectory = plan.trajectory
        if not change.get("wiggle", True):
            zero = np.zeros_like(trajectory.wiggle_from)
            trajectory = dataclasses.replace(trajectory, wiggle_from=zero, wiggle_to=zero)
        arm = plan.arm if change.get("sag", True) else PhysicalArm(plan.arm.robot, np.zeros(6))
        sense_ns = o.frame_stamp_ns - round(plan.config.camera_time_offset_s * 1e9)
        q = trajectory.servo_joints(
            (sense_ns - plan.config.start_time_ns) * 1e-9,
            servo_lag_s=change.get("servo_lag_s", m.servo_lag_s),
            ring_hz=m.ring_hz,
            ring_decay_s=m.ring_decay_s,
            ring_fraction=change.get("ring_fraction", m.ring_fraction),
        )
        led = apply_transform(o.optical2world, apply_transform(plan.camera.world2optical, arm.led_world(q)))
        led[~np.isfinite(o.led_world_m).all(axis=1)] = np.nan
        return dataclasses.replace(o, led_world_m=led)

    print("offset error (ms): pipeline, and calibrated from the simulator's true LED on the same frames:")
    print(f"  {'physics':26s} " + " ".join(f"{o.recording.split('_')[0]:>7s}" for o in observed))
    rows = {"pipeline (detected LED)": observed}
    rows.update({f"true LED, {k}": [true_led(o, v) for o in observed] for k, v in variants.items()})
    for label, obs in rows.items():
        cal = calibrate(obs, robot, params.calibrate)
        row = [(cal.camera_time_offset_s[o.recording] - TRUE_OFFSET_S) * 1000.0 for o in observed]
        print(f"  {label:26s} " + " ".join(f"{e:+7.2f}" for e in row))


def detection_lag(path: Path, result: Any) -> None:
    """The detected LED and the deprojected depth against the truth, and their lag fitted on the velocity."""
    from pipeline.io.tables import read_dataframe

    truth = read_dataframe(path.with_name(path.stem + ".truth.parquet"))
    m = as_dataframe(result.samples).merge(truth, on="stamp_ns", suffixes=("", "_true"))
    t = m["sense_stamp_ns"].to_numpy(np.int64) * 1e-9
    err = np.c_[m["led_u"] - m["led_u_true"], m["led_v"] - m["led_v_true"]].astype(np.float64)
    vel = np.c_[np.gradient(m["led_u_true"].to_numpy(float), t), np.gradient(m["led_v_true"].to_numpy(float), t)]
    ok = np.isfinite(err).all(axis=1) & (np.linalg.norm(np.nan_to_num(err, nan=9.0), axis=1) < 3.0)
    lag_px = -float(np.sum(err[ok] * vel[ok]) / np.sum(vel[ok] ** 2))
    depth = m["depth_m"].to_numpy(float) - m["led_depth_m"].to_numpy(float)
    dvel = np.gradient(m["led_depth_m"].to_numpy(float), t)
    okd = np.isfinite(depth) & (np.abs(np.nan_to_num(depth, nan=1.0)) < 0.01)
    bias = float(np.median(depth[okd]))
    lag_depth = -float(np.sum((depth[okd] - bias) * dvel[okd]) / np.sum(dvel[okd] ** 2))
    print(
        f"  {path.stem}: detected LED - truth median {np.median(np.linalg.norm(err[ok], axis=1)):.3f} px, lag "
        f"{lag_px * 1000:+.2f} ms ({ok.sum()} frames, up to {np.linalg.norm(vel[ok], axis=1).max():.0f} px/s); "
        f"depth - truth median {bias * 1000:+.3f} mm, lag {lag_depth * 1000:+.2f} ms"
    )


# ------------------------------------------------------------------------------------------- statuses


def status_figures(out: Path, recordings: list[Path], offset: float | str) -> None:
    import subprocess

    import yaml

    from pipeline.io.tables import STATUSES, read_dataframe

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["robot"] = str(ROOT / params["robot"])
    params["calibrate"]["enabled"] = True
    params["sync"]["camera_time_offset_s"] = offset
    params["camera"]["source"] = "tf_static"  # this figure is the offset's alone: camera and gate as before
    params["gate"].update(model="nominal", allow_rmse=0.025)
    tag = recordings[0].stem.split("_", 1)[1]
    params_path = out / f"params_{offset}.yaml"
    params_path.write_text(yaml.safe_dump(params))
    run = out / f"run_{tag}_offset_{offset}"
    command = [sys.executable, "-m", "pipeline.cli", "run", *map(str, recordings), "--params", str(params_path)]
    subprocess.run([*command, "--out", str(run), "--skip-train"], check=True, capture_output=True, cwd=ROOT)
    samples = read_dataframe(run / "samples.parquet")
    encoder = [f"encoder_joint_{i}" for i in range(1, 7)]
    print(f"sync.camera_time_offset_s: {offset}")
    for path in recordings:
        truth = read_dataframe(path.with_name(path.stem + ".truth.parquet"))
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


# ------------------------------------------------------------------------------------------- defaults


def sample_figures(out: Path) -> None:
    """The bundled sample through `armpipe run` with the project's params.yaml, against its truth."""
    import subprocess

    from pipeline.io.tables import read_dataframe
    from pipeline.params import first_pass_params, load_params
    from pipeline.run.chain import calibrate_and_apply, process_batch

    recordings = ROOT / "recordings"
    run = out / "sample_run"
    command = [sys.executable, "-m", "pipeline.cli", "run", str(recordings), "--params", str(ROOT / "params.yaml")]
    start = time.perf_counter()
    subprocess.run([*command, "--out", str(run), "--skip-train", "--no-progress"], check=True, cwd=ROOT)
    run_s = time.perf_counter() - start
    samples = read_dataframe(run / "samples.parquet")
    truth = read_dataframe(recordings / "lab_session_demo.truth.parquet")
    m = samples.merge(truth[["stamp_ns", "expected_status"]], on="stamp_ns")
    usable = m["expected_status"].isin(("accepted", "rmse_above_gate"))
    accepted = m["status"] == "accepted"
    rmse = m.loc[accepted, "rmse"].to_numpy(float) * 1000.0
    fk = m.loc[accepted, ["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
    cam = m.loc[accepted, ["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy(float)
    labels = np.linalg.norm(fk - cam, axis=1) * 1000.0
    summary = json.loads((run / "qa" / "summary.json").read_text())
    cal = summary.get("calibration", {})
    print(f"armpipe run recordings/ --params params.yaml --skip-train: {run_s:.1f} s")
    print(
        f"  accepted {int(accepted.sum())} of {len(m)}; frames with an LED, valid depth and joints (truth) "
        f"{int(usable.sum())}; accepted == those: {bool((accepted == usable).all())}"
    )
    print(f"  accepted RMSE median {np.median(rmse):.3f} mm, max {rmse.max():.3f} mm")
    print(f"  labels (FK) - camera LED: median {np.median(labels):.3f} mm, p95 {np.percentile(labels, 95):.3f} mm")
    print(f"  {cal.get('line', 'no calibration in the summary')}")
    gate = cal.get("gate", {})
    print(f"  gate: {gate.get('rule')} = {gate.get('allow_rmse_m', float('nan')) * 1000:.3f} mm")
    # the calibrate stage alone (fit + re-gating), in this process, after the first pass
    params = load_params(ROOT / "params.yaml")
    robot = params.load_robot()
    results = process_batch([recordings / "lab_session_demo.mcap"], first_pass_params(params), robot)
    start = time.perf_counter()
    calibrate_and_apply(results, params, robot, out / "sample_stage")
    print(f"  calibrate stage (fit, write, re-gate): {time.perf_counter() - start:.2f} s")


def as_dataframe(table: Any) -> Any:
    """A pipeline table (``pipeline.io.frame.Frame``) as a pandas DataFrame; a DataFrame as it is."""
    return table if hasattr(table, "iloc") else table.to_pandas()


def inject_wrong_detections(result: Any, truth_path: Path, rng: np.random.Generator) -> tuple[Any, Any, Any]:
    """``result`` with wrong detections on 5 % of its usable frames: the measured LED moved 5-20 mm in a random
    direction (optical frame, and the world columns through the recording's camera pose); also the frames moved
    and the frames that stay right (truth: detection, depth and joints right)."""
    from pipeline.geometry.transforms import apply_transform
    from pipeline.io.tables import read_dataframe
    from pipeline.stages.locate import CAMERA_COLUMNS

    truth = read_dataframe(truth_path)
    right = truth["expected_status"].isin(("accepted", "rmse_above_gate")).to_numpy().copy()
    usable = np.flatnonzero(right)
    wrong = np.sort(rng.choice(usable, size=len(usable) // 20, replace=False))
    direction = rng.normal(size=(len(wrong), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    optical = np.array(result.led_optical_m, dtype=np.float64)
    optical[wrong] += direction * rng.uniform(0.005, 0.020, size=(len(wrong), 1))
    samples = as_dataframe(result.samples).copy()
    o2w = np.asarray(result.summary.camera.optical2world, dtype=np.float64)
    samples.loc[wrong, list(CAMERA_COLUMNS)] = apply_transform(o2w, optical[wrong])
    right[wrong] = False
    return dataclasses.replace(result, samples=samples, led_optical_m=optical), wrong, right


def wrong_detection_figures(out: Path, recordings: list[Path], contract_allow_rmse: bool = False) -> None:
    """CONTRACT-only params; wrong detections 5-20 mm off injected after the first pass (5 % of usable frames)."""
    from pipeline.calibration.fit import load_calibration
    from pipeline.params import first_pass_params, params_from_dict
    from pipeline.run.chain import calibrate_and_apply, process_batch

    contract = {
        "robot": "robots/hex7bot_left.yaml",
        "camera": {"world_to_camera_link": {"xyz": [0.0, 0.018, 0.435], "rpy": [0.0, 0.0, 0.0]}},
        "sync": {"max_joint_gap_s": 0.1},
        "gate": {"x_range": 1.0, **({"allow_rmse": 0.025} if contract_allow_rmse else {})},
        "split": {"fractions": {"train": 0.8, "val": 0.1, "test": 0.1}, "seed": 42},
    }
    params = params_from_dict(contract, ROOT)
    robot = params.load_robot()
    results = process_batch(recordings, first_pass_params(params), robot)
    rng = np.random.default_rng(7)
    injected, rights = [], []
    for k, (path, result) in enumerate(zip(recordings, results, strict=True)):
        results[k], wrong, right = inject_wrong_detections(result, path.with_name(path.stem + ".truth.parquet"), rng)
        injected.append(wrong)
        rights.append(right)
    gated = calibrate_and_apply(results, params, robot, out / "wrong_run")
    adopted = load_calibration(out / "wrong_run").adopted
    print(f"CONTRACT-only params, wrong detections injected: {adopted.get('status')}; gate {adopted['gate']['rule']}")
    print(f"  auto gate {adopted['gate']['allow_rmse_m'] * 1000:.3f} mm; fallbacks: {adopted.get('fallbacks')}")
    if contract_allow_rmse:
        print("  the params file names gate.allow_rmse: 0.025: the gate used is 25 mm")
    for path, result, wrong, right in zip(recordings, gated, injected, rights, strict=True):
        accepted = as_dataframe(result.samples)["status"].to_numpy() == "accepted"
        applied = result.summary.calibration_applied
        neighbours = (
            f"; neighbour check {applied.neighbour_allow_rmse_m * 1000:.2f} mm, {applied.off_neighbours_frames} off"
            if applied is not None and applied.neighbour_allow_rmse_m is not None
            else "; no neighbour check"
        )
        print(
            f"  {path.stem}: precision {right[accepted].mean():.4f}, recall {accepted[right].mean():.4f} "
            f"({int(accepted.sum())} accepted, {int(right.sum())} right); wrong detections accepted "
            f"{int(accepted[wrong].sum())} of {len(wrong)}{neighbours}"
        )


if __name__ == "__main__":
    main()
