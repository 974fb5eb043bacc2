"""Camera moves on rendered simulated recordings: false alarms on a fixed camera, detection and time error of
a bumped one (pipeline/calibration/moves.py).

    python bench/camera_moves.py [--seeds N] [--first SEED] [--duration S] [--motion clean|default]
                                 [--cases fixed,t2,r0.2,b0,b2,br0.2,...] [--out FILE.json]

Each case is ``--seeds`` sessions (seeds FIRST, FIRST+1, ...; 320x240, a 30 ms clock offset and a /tf_static 4 mm
off, as tests/conftest.py's ``miscalibrated``) of ``--duration`` s: ``fixed`` has no move; ``tX`` moves the camera
by X mm and ``rX`` turns it by X degrees (a seeded random direction, in camera_link) at a seeded time in the middle
40 % of the session; ``bX`` is a batch of two recordings, the second seen after an X mm move (between them),
``brX`` the same with a turn by X degrees, ``b0`` two recordings through one fixed camera. A batch of two also gets
``between_holdout``: the held-out test of a move between its recordings (a refit with one camera pose per recording
against the one-camera fit on fit.py's held-out trajectories; measured here, not used by the product:
docs/calibration.md#camera-moves says why). Each goes through ingest, sync and locate, the calibration and the move
detection as ``armpipe run`` fits them (pipeline.calibration.moves.detect_camera_moves on the batch's calibration;
``adopted`` says whether the run's adoption rules, pipeline/calibration/adopt.py, would then use the fit: a
rejected fit falls back to the nominal references, and its segments with it). Printed and written per case: moves
found (a fixed camera: false alarms), detections within 1 s of the truth, the time error, the found LED shift
against the true one (the median distance by which the old pose misplaces the LED of the moved frames), and the
largest statistics of the one-camera fit against their bars: the between-dwell T (``calibrate.move_threshold``)
and the jump while the arm moves (``MOTION_RATIO`` in pipeline/calibration/moves.py).

``--motion clean``: an arm that does what its encoders report (no servo wiggle, lag, ringing or sag);
``default``: the simulator's default physics (a 15 mrad per-dwell servo wiggle moves the LED by about 2 mm
from one dwell to the next, which no DH model can follow: the noise a move must stand out of).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.calibration.fit import calibrate, observations_from_samples  # noqa: E402
from pipeline.calibration.moves import largest_motion_statistic, largest_statistic  # noqa: E402
from pipeline.geometry.transforms import invert_transform, transform_from_xyz_rpy  # noqa: E402
from pipeline.params import first_pass_params, load_params  # noqa: E402
from pipeline.run.chain import process_batch  # noqa: E402
from pipeline.simulate import SimConfig, simulate_session  # noqa: E402
from pipeline.simulate.motion import MotionConfig  # noqa: E402
from pipeline.stages.calibrate import input_from_result  # noqa: E402

CLEAN = {"motion": MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0), "sag_rad_per_m": (0.0,) * 6}


def move_config(case: str, seed: int, duration_s: float) -> dict[str, Any]:
    """SimConfig fields of a case: none for ``fixed``, else a seeded direction and time (``bX``: X mm before
    the recording, i.e. between the batch's two recordings)."""
    if case == "fixed" or case in ("b0", "br0"):  # b0: a fixed camera over the batch's two recordings
        return {}
    if case.startswith("br"):  # a turn by X degrees between the two recordings
        direction = np.random.default_rng([seed, 0xB0B]).normal(size=3)
        rpy = direction / np.linalg.norm(direction) * np.radians(float(case[2:]))
        return {"camera_move_time_s": 0.0, "camera_move_rpy": tuple(rpy)}
    kind, size = case[0], float(case[1:])
    if kind == "b":
        direction = np.random.default_rng([seed, 0xB0B]).normal(size=3)
        return {"camera_move_time_s": 0.0, "camera_move_xyz": tuple(direction / np.linalg.norm(direction) * size / 1e3)}
    rng = np.random.default_rng([seed, 0xB0B])
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    at = float(rng.uniform(0.3, 0.7) * duration_s)
    if kind == "t":
        return {"camera_move_time_s": at, "camera_move_xyz": tuple(direction * size / 1000.0)}
    return {"camera_move_time_s": at, "camera_move_rpy": tuple(direction * np.radians(size))}


def true_shift_mm(truth: pd.DataFrame) -> float:
    """Median distance by which the pose before the move misplaces the true LED of the moved frames."""
    moved = truth["camera_pose_index"].to_numpy() == 1
    if not moved.any():
        return 0.0
    names = ("x", "y", "z", "roll", "pitch", "yaw")

    def pose(row: pd.Series) -> np.ndarray:
        v = [float(row[f"camera_link_{n}"]) for n in names]
        return transform_from_xyz_rpy(v[:3], v[3:])

    if moved.all():  # moved before the recording: nothing in it saw the pose before
        return 0.0
    before, after = pose(truth[~moved].iloc[0]), pose(truth[moved].iloc[0])
    m = before @ invert_transform(after)
    w = truth.loc[moved, ["led_world_x", "led_world_y", "led_world_z"]].to_numpy(np.float64)
    return float(np.median(np.linalg.norm(w @ m[:3, :3].T + m[:3, 3] - w, axis=1)) * 1000.0)


def between_holdout(obs, one, robot, params) -> dict[str, Any] | None:
    """The held-out test of a move between a batch's two recordings (measured here, not in the product): the
    calibration fitted again with a second camera pose from the later recording's first frame on (the arm and
    the rest shared; pipeline.calibration.moves' refit, both poses registered on the fitted trajectories only)
    against the one-camera fit ``one``, on fit.py's held-out trajectories (never fitted nor registered on).
    ``H = sum_u (m1_u - m2_u) / median_u m2_u`` over held-out trajectories u, ``m`` a trajectory's median
    squared 3-D residual through one pose (1) and two (2); ``rms*_mm`` the root of the mean of m."""
    from pipeline.calibration import moves as mv
    from pipeline.calibration.fit import frame_masks

    cal_params = params.calibrate
    frames = mv._usable_frames(obs, cal_params)
    if len(frames.names) < 2:
        return None
    _, holdout, _ = frame_masks(tuple(obs), cal_params)
    hold = np.array([bool(holdout[o][r]) for o, r in zip(frames.obs_index, frames.row, strict=True)])

    def subset(sel: np.ndarray):
        return dataclasses.replace(
            frames,
            **{
                f: getattr(frames, f)[sel]
                for f in ("recording", "stamp_ns", "unit", "observed", "obs_index", "row", "two_lights")
            },
        )

    train = subset(~hold)
    first = int(np.flatnonzero(train.recording == 1)[0])
    refit, poses = mv._refit(one, obs, train, [first], robot, cal_params, 0.0, [None])
    base = mv._segment_poses(one, obs, train, [], cal_params.f_scale_m)
    split = int(np.flatnonzero(frames.recording == 1)[0])

    def unit_ms(cal, firsts, segment_poses) -> tuple[np.ndarray, np.ndarray]:
        world = mv._predicted_world(cal, obs, frames)
        seg = np.searchsorted(np.asarray(firsts, dtype=np.int64), np.arange(len(frames.row)), side="right")
        res = np.full_like(world, np.nan)
        for k, pose in enumerate(segment_poses):
            w2o = invert_transform(pose)
            pick = seg == k
            res[pick] = world[pick] @ w2o[:3, :3].T + w2o[:3, 3] - frames.observed[pick]
        sq = (res**2).sum(axis=1)
        ok = hold & np.isfinite(sq)
        ids = np.unique(frames.unit[ok])
        return np.array([np.median(sq[ok & (frames.unit == k)]) for k in ids]), ids

    m1, _ = unit_ms(one, [], base)
    m2, _ = unit_ms(refit, [split], poses)
    step_mm, step_deg = mv._step(poses[0], poses[1])
    return {
        "H": round(float((m1 - m2).sum() / np.median(m2)), 2),
        "heldout_trajectories": len(m1),
        "rms1_mm": round(float(np.sqrt(m1.mean())) * 1e3, 2),
        "rms2_mm": round(float(np.sqrt(m2.mean())) * 1e3, 2),
        "pose_step_mm": round(step_mm, 2),
        "pose_step_deg": round(step_deg, 3),
    }


def run_session(
    path: Path | list[Path], params, robot
) -> tuple[Any, tuple[float, float], str | None, dict[str, Any] | None]:
    """The moves ``armpipe run``'s calibration finds (pipeline.stages.calibrate.fit_calibration: the fit, its
    move detection, and the fallbacks: with the arm refused, the camera-and-offsets fit looks again), the
    largest between-dwell and while-moving statistics of the one-camera fit, whether the run adopts the arm
    (None: it does; else the rejection line), and a batch of two recordings' held-out test of a move between
    them (``between_holdout``)."""
    from pipeline.stages.calibrate import fit_calibration

    results = process_batch(path if isinstance(path, list) else [path], first_pass_params(params), robot)
    inputs = [input_from_result(r) for r in results if hasattr(r, "samples")]
    samples = pd.concat([i.frames.to_pandas() for i in inputs], ignore_index=True)
    streams = {i.recording: (i.joint_stamp_ns, i.joints) for i in inputs}
    obs = observations_from_samples(samples, streams, {i.recording: i.optical2world for i in inputs}, params.split)
    one = calibrate(obs, robot, params.calibrate)
    t_max, _, _ = largest_statistic(obs, one, params.calibrate)
    t_max = (t_max, largest_motion_statistic(obs, one, params.calibrate))
    run = fit_calibration(inputs, params, robot)
    arm = (run.adopted or {}).get("arm", "calibrated")
    why = None if arm == "calibrated" else "; ".join((run.adopted or {}).get("fallbacks") or [arm])
    return run.camera_moves, t_max, why, between_holdout(obs, one, robot, params)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first", type=int, default=100)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--motion", choices=("clean", "default"), default="default")
    ap.add_argument("--cases", default="fixed,t2,r0.2,t5,r0.5")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    params = load_params(ROOT / "params.yaml")
    robot = params.load_robot()
    extra = CLEAN if args.motion == "clean" else {}
    report: dict[str, Any] = {
        "command": "python bench/camera_moves.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "duration_s": args.duration,
        "motion": args.motion,
        "threshold": params.calibrate.move_threshold,
        "cases": {},
    }
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="armpipe-moves-") as tmp:
        for case in args.cases.split(","):
            rows = []
            for seed in range(args.first, args.first + args.seeds):
                fields = move_config(case, seed, args.duration)
                config = SimConfig(
                    duration_s=args.duration,
                    seed=seed,
                    width=320,
                    height=240,
                    camera_time_offset_s=0.030,
                    tf_static_error_xyz=(0.004, -0.002, 0.003),
                    **extra,
                    **fields,
                )
                path = Path(tmp) / f"{case}_{seed}.mcap"
                sim = simulate_session(path, config)
                truth = pd.read_parquet(sim.truth)
                batch: Path | list[Path] = path
                if case.startswith("b"):  # a fixed-camera recording first, then this one, after the move
                    before = Path(tmp) / f"{case}_{seed}_a.mcap"
                    earlier = dataclasses.replace(
                        config,
                        seed=seed + 1000,
                        camera_move_time_s=None,
                        start_time_ns=config.start_time_ns - round((args.duration + 5.0) * 1e9),
                    )
                    simulate_session(before, earlier)
                    batch = [before, path]
                found, t_max, rejected, between = run_session(batch, params, robot)
                moves = found.moves if found is not None else ()
                true_t = fields.get("camera_move_time_s")
                row: dict[str, Any] = {
                    "seed": seed,
                    "true_time_s": true_t,
                    "true_shift_mm": round(true_shift_mm(truth), 3) if not case.startswith("b") else None,
                    "true_move_mm_deg": [
                        round(float(truth["camera_move_m"].iloc[0]) * 1e3, 3),
                        round(float(np.degrees(truth["camera_move_rad"].iloc[0])), 3),
                    ],
                    "found": [
                        {
                            "time_s": round(m.time_s, 3),
                            "shift_mm": round(m.shift_mm, 3),
                            "statistic": round(m.statistic, 1),
                            "kind": m.kind,
                        }
                        for m in moves
                    ],
                    "t_max_one_camera": round(t_max[0], 1),
                    "motion_max_one_camera": round(t_max[1], 1),
                    "adopted": rejected is None,
                    **({"between_holdout": between} if between is not None else {}),
                }
                if true_t is not None:
                    hits = [m for m in moves if abs(m.time_s - true_t) <= 1.0 and m.recording == path.stem]
                    row["detected"] = bool(hits)
                    row["time_error_s"] = round(min((m.time_s - true_t for m in moves), key=abs), 3) if moves else None
                    row["false_alarms"] = len(moves) - min(len(hits), 1)
                else:
                    row["false_alarms"] = len(moves)
                rows.append(row)
                print(case, json.dumps(row), flush=True)
            summary: dict[str, Any] = {
                "sessions": len(rows),
                "false_alarms": int(sum(r["false_alarms"] for r in rows)),
                "t_max_one_camera": max(r["t_max_one_camera"] for r in rows),
                "motion_max_one_camera": max(r["motion_max_one_camera"] for r in rows),
                "adopted": int(sum(r["adopted"] for r in rows)),
            }
            if any("between_holdout" in r for r in rows):
                summary["between_H"] = sorted(r["between_holdout"]["H"] for r in rows if "between_holdout" in r)
            if "detected" in rows[0]:
                errors = [abs(r["time_error_s"]) for r in rows if r["detected"]]
                summary["detected"] = int(sum(r["detected"] for r in rows))
                summary["time_error_s_max"] = max(errors) if errors else None
                summary["shift_error_mm_max"] = (
                    max(abs(r["found"][0]["shift_mm"] - r["true_shift_mm"]) for r in rows if r["detected"])
                    if errors and rows[0]["true_shift_mm"] is not None
                    else None
                )
            report["cases"][case] = {"summary": summary, "sessions": rows}
            print(case, json.dumps(summary), flush=True)
    report["seconds"] = round(time.perf_counter() - start, 1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
