"""IK over the reachable workspace: FK(IK(pose)) of ik.onnx against issue 11's target (median <= 0.1 mm, p95 <= 1 mm).

Trains one IK network (``--hidden``, ``--epochs`` on ``--n-train`` random-joint nominal-FK rows of the Hex7bot left
arm, seeded, CPU, one thread) and exports it three ways with pipeline.learning.train.ik_export_module:

- ``net``: the network alone (``ik_refine_steps: 0``);
- ``net+8 steps``: the network's guess and 8 Levenberg-Marquardt steps (ik.onnx before the seeds);
- ``net+seeds``: the guess and ``--seeds`` fixed joint-box seeds, ``--steps`` steps each, the best per pose
  (params.yaml's defaults: what ``armpipe train`` writes now).

Each is scored through onnxruntime (one thread, float32 in and out) on ``--n-poses`` poses = nominal FK of joints
drawn uniformly within the robot's limits (seed ``--seed``; poses behind the base included): FK(IK(pose)) position
error (mm) and geodesic orientation error (deg), median / p95 / max, the share beyond 1 mm, p95 behind the base;
plus the ONNX file size and onnxruntime wall time per batch (1, 100 and all poses; best of 3). Writes
bench/results/ik.json unless ``--no-write``.

    .venv/bin/python bench/bench_ik.py                     # ~3-5 min on the shared 2 cores
    .venv/bin/python bench/bench_ik.py --epochs 5 --no-write   # smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.geometry.kinematics import forward_pose  # noqa: E402
from pipeline.geometry.robot import load_robot  # noqa: E402
from pipeline.io.atomic import write_json_atomic  # noqa: E402
from pipeline.learning.evaluate import geodesic_error_deg, position_error_mm  # noqa: E402
from pipeline.learning.onnx_export import export_onnx, onnx_session, run_onnx  # noqa: E402
from pipeline.learning.train import LabelledRows, ik_export_module, torch_threads, train_ik  # noqa: E402
from pipeline.params import TrainParams, load_params  # noqa: E402

TARGETS = {"median_mm": 0.1, "p95_mm": 1.0}


def random_rows(robot, n: int, seed: int) -> LabelledRows:
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, (n, 6))
    return LabelledRows(q, forward_pose(robot, q))


def _stats(values: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "max": float(np.max(values)),
    }


def score(path: Path, robot, pose: np.ndarray) -> dict:
    """FK(IK(pose)) errors of one ik.onnx and its onnxruntime time per batch."""
    session = onnx_session(path)
    joints = run_onnx(session, pose)
    reached = forward_pose(robot, joints)
    err_mm = position_error_mm(reached, pose)
    rot_deg = geodesic_error_deg(reached[:, 3:], pose[:, 3:])
    behind = pose[:, 0] < robot.base2world[0, 3]
    timing = {}
    for n in (1, 100, len(pose)):
        run_onnx(session, pose[:n])
        runs = []
        for _ in range(3):
            start = time.perf_counter()
            run_onnx(session, pose[:n])
            runs.append(time.perf_counter() - start)
        timing[f"batch_{n}_ms"] = round(min(runs) * 1000, 2)
    inside = bool(((joints >= robot.lower - 1e-6) & (joints <= robot.upper + 1e-6)).all())
    return {
        "position_error_mm": _stats(err_mm),
        "orientation_error_deg": _stats(rot_deg),
        "share_above_1mm": float(np.mean(err_mm > 1.0)),
        "behind_base_p95_mm": float(np.percentile(err_mm[behind], 95)),
        "behind_base_poses": int(behind.sum()),
        "joints_within_limits": inside,
        "onnx_bytes": path.stat().st_size,
        "onnxruntime_ms": timing,
    }


def variants(config: TrainParams) -> dict[str, TrainParams]:
    return {
        "net": dataclasses.replace(config, ik_refine_steps=0),
        "net+8 steps": dataclasses.replace(config, ik_refine_steps=8, ik_refine_seeds=0, ik_refine_retry_seeds=0),
        "net+seeds": config,
    }


def run(args: argparse.Namespace) -> dict:
    robot = load_robot(ROOT / "robots" / "hex7bot_left.yaml")
    base = load_params(ROOT / "params.yaml").train
    config = dataclasses.replace(
        base,
        ik_hidden=tuple(args.hidden),
        ik_epochs=args.epochs,
        batch_size=128,
        synth_samples=0,
        ik_refine_steps=args.steps,
        ik_refine_seeds=args.seeds,
    )
    torch.manual_seed(config.seed)
    with torch_threads(1):
        start = time.perf_counter()
        net, fit = train_ik(
            config,
            random_rows(robot, args.n_train, 5),
            random_rows(robot, max(args.n_train // 10, 10), 6),
            robot,
            None,  # label_source fk: IK trains through the analytic kinematics, no FK network needed
            torch.device("cpu"),
        )
        train_s = time.perf_counter() - start
        pose = random_rows(robot, args.n_poses, args.seed).pose
        results = {}
        with tempfile.TemporaryDirectory(prefix="armpipe-bench-ik-") as tmp:
            for name, cfg in variants(config).items():
                module = ik_export_module(cfg, net, robot)
                start = time.perf_counter()
                extra = () if module is net else ("no_solution",)  # ik.onnx's flag output (FlaggedIk)
                path = export_onnx(module, Path(tmp) / "ik.onnx", "pose", "joints", extra)
                export_s = time.perf_counter() - start
                results[name] = {
                    "steps": int(cfg.ik_refine_steps),
                    "seeds": int(cfg.ik_refine_seeds) if cfg.ik_refine_steps else 0,
                    "export_s": round(export_s, 1),
                    **score(path, robot, pose),
                }
                print(f"  scored {name}", flush=True)
    now = results["net+seeds"]["position_error_mm"]
    checks = {"median_mm": now["median"] <= TARGETS["median_mm"], "p95_mm": now["p95"] <= TARGETS["p95_mm"]}
    return {
        "benchmark": "ik",
        "robot": robot.name,
        "network": {"hidden": list(args.hidden), "epochs": args.epochs, "n_train": args.n_train},
        "train_seconds": round(train_s, 1),
        "best_epoch": fit.best_epoch,
        "poses": {"n": args.n_poses, "seed": args.seed, "sampling": "uniform joints within the limits, nominal FK"},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "load": os.getloadavg()},
        "targets": TARGETS,
        "variants": results,
        "targets_met": checks,
    }


def print_table(result: dict) -> None:
    print(f"{'FK(IK(pose)), ' + str(result['poses']['n']) + ' workspace poses':42s}", end="")
    names = list(result["variants"])
    print("".join(f"{n:>14s}" for n in names) + "   target")
    rows = [
        ("position median (mm)", lambda v: v["position_error_mm"]["median"], "<= 0.1"),
        ("position p95 (mm)", lambda v: v["position_error_mm"]["p95"], "<= 1"),
        ("position max (mm)", lambda v: v["position_error_mm"]["max"], ""),
        ("share > 1 mm", lambda v: v["share_above_1mm"], ""),
        ("p95 behind the base (mm)", lambda v: v["behind_base_p95_mm"], ""),
        ("orientation median (deg)", lambda v: v["orientation_error_deg"]["median"], ""),
        ("orientation p95 (deg)", lambda v: v["orientation_error_deg"]["p95"], ""),
        ("onnxruntime, 1 pose (ms)", lambda v: v["onnxruntime_ms"]["batch_1_ms"], ""),
        ("onnxruntime, 100 poses (ms)", lambda v: v["onnxruntime_ms"]["batch_100_ms"], ""),
        (
            f"onnxruntime, {result['poses']['n']} poses (ms)",
            lambda v: v["onnxruntime_ms"][f"batch_{result['poses']['n']}_ms"],
            "",
        ),
        ("ik.onnx size (kB)", lambda v: v["onnx_bytes"] / 1000, ""),
        ("export (s)", lambda v: v["export_s"], ""),
    ]
    for label, get, target in rows:
        print(f"{label:42s}" + "".join(f"{get(result['variants'][n]):14.4g}" for n in names) + f"   {target}")
    print(f"targets met (net+seeds): {result['targets_met']}; load average {result['machine']['load']}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[128, 128])
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--n-train", type=int, default=6000)
    parser.add_argument("--n-poses", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--steps", type=int, default=TrainParams().ik_refine_steps)
    parser.add_argument("--seeds", type=int, default=TrainParams().ik_refine_seeds)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "ik.json")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    result = run(args)
    print_table(result)
    if not args.no_write:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    return 0 if all(result["targets_met"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
