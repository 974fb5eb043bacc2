"""Training on the bundled sample (issue 26) and ik.onnx's tail (issue 23 item 5), against a baseline in the same run.

What it does:

1. ``armpipe run recordings/ --params params.yaml --out WORK/run --skip-train``: the sample's splits, once.
2. Per configuration, ``armpipe train --splits WORK/run/splits --params P --out WORK/<name>`` as a subprocess:
   its wall seconds and CPU seconds (user + sys of the child, all its threads).
   ``current``: params.yaml as it is. ``baseline`` (``--baseline``): params.yaml with the train section of
   issue 26 (4x256 FK and IK nets, 200 / 150 epochs, patience 30, 20k synthetic samples, no residual, one
   thread); or ``--baseline-models DIR`` scores models trained before (no training time then).
3. Each configuration's fk.onnx / ik.onnx scored through onnxruntime (one thread, float32 in and out) on
   ``--n`` joint vectors drawn uniformly in the robot's joint box (seed ``--seed``), poses = their analytic FK:
   FK position error (mm) median / p95 / max and orientation median (deg); IK FK(IK(pose)) position error
   median / p99.9 / max, share beyond 1 mm, orientation p99.9 / max; where ik.onnx has the ``no_solution``
   output, the share flagged and whether the flag is true exactly where FK(IK) misses the tolerance.
4. ``--demo``: the issue's command itself, ``armpipe run recordings/ --params params.yaml --out WORK/demo``
   (training included), wall and CPU seconds.

Prints one table with current / baseline ratios and writes bench/results/train.json unless ``--no-write``.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_train.py --demo --baseline-models out/base/models
    PYTHONPATH=$PWD .venv/bin/python bench/bench_train.py --demo --baseline   # trains the baseline too (~190 CPU-s)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.geometry.kinematics import forward_pose  # noqa: E402
from pipeline.io.atomic import write_json_atomic  # noqa: E402
from pipeline.learning.evaluate import geodesic_error_deg  # noqa: E402
from pipeline.learning.onnx_export import onnx_session  # noqa: E402
from pipeline.params import load_params  # noqa: E402

ARMPIPE = [sys.executable, "-m", "pipeline.cli"]
# issue 26's train section: what params.yaml said before this benchmark's change
BASELINE_TRAIN = {
    "fk_residual": False,
    "hidden": [256, 256, 256, 256],
    "ik_hidden": [256, 256, 256, 256],
    "epochs": 200,
    "ik_epochs": 150,
    "patience": 30,
    "synth_samples": 20000,
    "threads": 1,
    "ik_refine_steps": 16,
    "ik_refine_seeds": 16,
    "ik_refine_retry_seeds": 0,
}
TARGETS = {"fk_median_mm": 0.2, "ik_median_mm": 0.1, "ik_p999_mm": 1.0, "ik_max_mm": 5.0, "demo_wall_s_quiet": 60.0}


def timed(cmd: list[str], log: Path) -> dict[str, float]:
    """Run ``cmd`` (its output into ``log``); wall and CPU seconds of the child."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with open(log, "wb") as fh:
        proc = subprocess.run(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, env=os.environ.copy())
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}); see {log}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}


def params_file(work: Path, name: str, train: dict | None) -> Path:
    """params.yaml with ``train`` keys replaced, written to ``work`` (the robot path made absolute)."""
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["robot"] = str((ROOT / raw["robot"]).resolve())
    raw["recordings"] = str((ROOT / raw["recordings"]).resolve())
    if train:
        raw["train"] = {**raw["train"], **train}
    path = work / f"{name}.params.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _run(session, values: np.ndarray) -> list[np.ndarray]:
    return session.run(None, {session.get_inputs()[0].name: np.ascontiguousarray(values, dtype=np.float32)})


def score(models: Path, robot, n: int, seed: int) -> dict:
    """FK and FK(IK) errors of ``models`` on ``n`` random joint vectors in the joint box (see the module doc)."""
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, (n, 6))
    pose = forward_pose(robot, q)
    fk = _run(onnx_session(models / "fk.onnx"), q)[0].astype(np.float64)
    fk_mm = np.linalg.norm(fk[:, :3] - pose[:, :3], axis=1) * 1000
    ik_session = onnx_session(models / "ik.onnx")
    start = time.process_time()
    outputs = _run(ik_session, pose)
    ik_cpu = time.process_time() - start
    reached = forward_pose(robot, outputs[0].astype(np.float64))
    ik_mm = np.linalg.norm(reached[:, :3] - pose[:, :3], axis=1) * 1000
    ik_deg = geodesic_error_deg(reached[:, 3:], pose[:, 3:])
    out = {
        "fk_median_mm": float(np.median(fk_mm)),
        "fk_p95_mm": float(np.percentile(fk_mm, 95)),
        "fk_max_mm": float(fk_mm.max()),
        "fk_orientation_median_deg": float(np.median(geodesic_error_deg(fk[:, 3:], pose[:, 3:]))),
        "ik_median_mm": float(np.median(ik_mm)),
        "ik_p999_mm": float(np.percentile(ik_mm, 99.9)),
        "ik_max_mm": float(ik_mm.max()),
        "ik_share_beyond_1mm": float((ik_mm > 1.0).mean()),
        "ik_orientation_p999_deg": float(np.percentile(ik_deg, 99.9)),
        "ik_orientation_max_deg": float(ik_deg.max()),
        "ik_onnx_cpu_s": round(ik_cpu, 2),
    }
    names = [o.name for o in ik_session.get_outputs()]
    if "no_solution" in names:
        flag = outputs[names.index("no_solution")].astype(bool)
        card = json.loads((models / "ik.card.json").read_text())
        tol = card["ik_tolerance"]
        miss = (ik_mm > tol["position_m"] * 1000) | (ik_deg > tol["orientation_deg"])
        unflagged = ik_mm[~flag]
        out.update(
            {
                "ik_share_flagged": float(flag.mean()),
                "ik_flag_equals_miss": bool(np.array_equal(flag, miss)),
                "ik_flag_mismatches": int((flag != miss).sum()),
                "ik_unflagged_p999_mm": float(np.percentile(unflagged, 99.9)) if len(unflagged) else None,
                "ik_unflagged_max_mm": float(unflagged.max()) if len(unflagged) else None,
            }
        )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000, help="held-out joint vectors")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--baseline", action="store_true", help="train issue 26's configuration too")
    parser.add_argument("--baseline-models", type=Path, help="score these models as the baseline instead")
    parser.add_argument("--demo", action="store_true", help="time the whole demo command (training included)")
    parser.add_argument("--keep", type=Path, help="keep the work folder here")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    robot = load_params(ROOT / "params.yaml").load_robot()
    tmp = tempfile.TemporaryDirectory(prefix="armpipe-bench-train-")
    work = args.keep if args.keep else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    recordings = str(ROOT / "recordings")
    current_params = params_file(work, "current", None)
    timed(
        [*ARMPIPE, "run", recordings, "--params", str(current_params), "--out", str(work / "run"), "--skip-train"],
        work / "splits.log",
    )
    splits = work / "run" / "splits"
    configs: dict[str, Path | None] = {"current": current_params}
    if args.baseline:
        configs["baseline"] = params_file(work, "baseline", BASELINE_TRAIN)
    runs: dict[str, dict] = {}
    for name, params in configs.items():
        print(f"training {name} ...", flush=True)
        models = work / name
        train = timed(
            [*ARMPIPE, "train", "--splits", str(splits), "--params", str(params), "--out", str(models)],
            work / f"{name}.log",
        )
        runs[name] = {"train": train, **score(models, robot, args.n, args.seed)}
        print(f"  {name}: {json.dumps(runs[name])}", flush=True)
    if args.baseline_models and "baseline" not in runs:
        runs["baseline"] = {"train": None, **score(args.baseline_models, robot, args.n, args.seed)}
        print(f"  baseline (scored only): {json.dumps(runs['baseline'])}", flush=True)
    if args.demo:
        print("demo command ...", flush=True)
        runs["current"]["demo"] = timed(
            [*ARMPIPE, "run", recordings, "--params", str(current_params), "--out", str(work / "demo")],
            work / "demo.log",
        )

    cur, base = runs["current"], runs.get("baseline")
    keys = [k for k in cur if isinstance(cur[k], float | int) and not isinstance(cur[k], bool)]
    print(f"\n{'figure':32} {'current':>12} {'baseline':>12} {'cur/base':>9}")
    rows = [
        ("train_cpu_s", cur["train"]["cpu_s"], base["train"]["cpu_s"] if base and base["train"] else None),
        ("train_wall_s", cur["train"]["wall_s"], base["train"]["wall_s"] if base and base["train"] else None),
    ]
    rows += [(k, cur[k], base.get(k) if base else None) for k in keys]
    ratios = {}
    for k, c, b in rows:
        ratio = (c / b) if (b not in (None, 0) and c is not None) else None
        ratios[k] = ratio
        b_text = "-" if b is None else f"{b:12.4g}"
        print(f"{k:32} {c:12.4g} {b_text:>12} {'-' if ratio is None else f'{ratio:9.3g}':>9}")
    if "demo" in cur:
        print(f"demo command: {cur['demo']['wall_s']} s wall, {cur['demo']['cpu_s']} CPU-s")
    met = {
        "fk_median_mm": cur["fk_median_mm"] <= TARGETS["fk_median_mm"],
        "ik_median_mm": cur["ik_median_mm"] <= TARGETS["ik_median_mm"],
        "ik_p999_mm": cur["ik_p999_mm"] <= TARGETS["ik_p999_mm"],
        "ik_max_mm": cur["ik_max_mm"] <= TARGETS["ik_max_mm"],
        "ik_flag_equals_miss": bool(cur.get("ik_flag_equals_miss", False)),
    }
    print("targets met:", json.dumps(met))
    result = {
        "benchmark": "train",
        "held_out": {"n": args.n, "seed": args.seed, "sampling": "uniform joints in the joint box, nominal FK"},
        "targets": TARGETS,
        "targets_met": met,
        "runs": runs,
        "ratios_current_over_baseline": ratios,
        "machine": {"cpu_count": os.cpu_count(), "load": list(os.getloadavg()), "platform": platform.platform()},
    }
    if not args.no_write:
        write_json_atomic(ROOT / "bench" / "results" / "train.json", result)
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
