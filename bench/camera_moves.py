"""Camera moves on rendered simulated recordings: false alarms on a fixed camera, detection and time error of
a bumped one (pipeline/calibration/moves.py).

    python bench/camera_moves.py [--seeds N] [--first SEED] [--duration S] [--motion clean|default]
                                 [--cases fixed,t2,r0.2,...] [--out FILE.json]

Each case is ``--seeds`` sessions (seeds FIRST, FIRST+1, ...; 320x240, a 30 ms clock offset and a /tf_static
4 mm off, as tests/conftest.py's ``miscalibrated``) of ``--duration`` s: ``fixed`` has no move; ``tX`` moves
the camera by X mm and ``rX`` turns it by X degrees (a seeded random direction, in camera_link) at a seeded
time in the middle 40 % of the session; ``bX`` is a batch of two recordings, the second seen after an X mm move
(between them). Each goes through ingest, sync and locate, the calibration and the
move detection as ``armpipe run`` fits them (pipeline.calibration.moves.detect_camera_moves on the batch's
calibration; ``adopted`` says whether the run's adoption rules, pipeline/calibration/adopt.py, would then use
the fit: a rejected fit falls back to the nominal references, and its segments with it). Printed and
written per case: moves found (a fixed camera: false alarms), detections within 1 s of the truth, the time
error, the found LED shift against the true one (the median distance by which the old pose misplaces the LED
of the moved frames), and the largest statistic T against ``calibrate.move_threshold``.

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
from pipeline.calibration.moves import largest_statistic  # noqa: E402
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
    if case == "fixed":
        return {}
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


def run_session(path: Path | list[Path], params, robot) -> tuple[Any, float, str | None]:
    """The detection on the batch's calibration as ``armpipe run`` fits it (pipeline/calibration/moves.py),
    the largest between-dwell statistic of the one-camera fit, and whether the run would adopt the fit (None:
    it would; else calib2's rejection line: a rejected fit falls back to nominal references, moves and all)."""
    from pipeline.calibration.adopt import rejection
    from pipeline.calibration.fit import calibration_to_dict
    from pipeline.calibration.moves import detect_camera_moves

    results = process_batch(path if isinstance(path, list) else [path], first_pass_params(params), robot)
    inputs = [input_from_result(r) for r in results if hasattr(r, "samples")]
    samples = pd.concat([i.frames for i in inputs], ignore_index=True)
    streams = {i.recording: (i.joint_stamp_ns, i.joints) for i in inputs}
    obs = observations_from_samples(samples, streams, {i.recording: i.optical2world for i in inputs}, params.split)
    one = calibrate(obs, robot, params.calibrate)
    t_max, _, _ = largest_statistic(obs, one, params.calibrate)
    refit, moves = detect_camera_moves(obs, robot, one, params.calibrate)
    return moves, t_max, rejection(calibration_to_dict(refit))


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
                found, t_max, rejected = run_session(batch, params, robot)
                moves = found.moves if found is not None else ()
                true_t = fields.get("camera_move_time_s")
                row: dict[str, Any] = {
                    "seed": seed,
                    "true_time_s": true_t,
                    "true_shift_mm": round(true_shift_mm(truth), 3) if not case.startswith("b") else float(case[1:]),
                    "found": [
                        {
                            "time_s": round(m.time_s, 3),
                            "shift_mm": round(m.shift_mm, 3),
                            "statistic": round(m.statistic, 1),
                        }
                        for m in moves
                    ],
                    "t_max_one_camera": round(t_max, 1),
                    "adopted": rejected is None,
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
                "adopted": int(sum(r["adopted"] for r in rows)),
            }
            if case != "fixed":
                errors = [abs(r["time_error_s"]) for r in rows if r["detected"]]
                summary["detected"] = int(sum(r["detected"] for r in rows))
                summary["time_error_s_max"] = max(errors) if errors else None
                summary["shift_error_mm_max"] = (
                    max(abs(r["found"][0]["shift_mm"] - r["true_shift_mm"]) for r in rows if r["detected"])
                    if errors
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
