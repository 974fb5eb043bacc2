"""Models benchmark: the default FK/IK networks vs the seed's 6-128-64-6 on the same synthetic data.

Data: 40k/5k/5k random-joint samples of the Hex7bot (left arm) labelled by the nominal FK, written as
split Parquet files. Both architectures are trained by ``train_models`` (CPU, ``train.threads``) and
scored by ``evaluate_models`` through onnxruntime on the test split. Targets:

- FK: median position error <= 1 mm, p95 <= 3 mm, median orientation error <= 0.5 deg;
- IK (ik.onnx: the network plus the refinement from its guess and the fixed seeds, pipeline.learning.ik_refine):
  FK(IK(pose)) position error median <= 0.1 mm and p95 <= 1 mm (issue 11; the network alone was held to a
  5 mm median before the refinement);
- training of each network within 10 minutes.

Prints a table with the seed/default error ratios and writes bench/results/models.json.

    .venv/bin/python bench/bench_models.py            # the full run (~10-20 min on 2 cores)
    .venv/bin/python bench/bench_models.py --quick    # a 2-minute smoke run (small data, few epochs)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.io.atomic import write_json_atomic  # noqa: E402
from pipeline.learning.evaluate import evaluate_models  # noqa: E402
from pipeline.learning.synth import write_synth_splits  # noqa: E402
from pipeline.learning.train import train_models  # noqa: E402
from pipeline.params import load_params, params_from_dict  # noqa: E402

TARGETS = {
    "fk_position_median_mm": 1.0,
    "fk_position_p95_mm": 3.0,
    "fk_orientation_median_deg": 0.5,
    "ik_fk_of_ik_position_median_mm": 0.1,
    "ik_fk_of_ik_position_p95_mm": 1.0,
    "train_seconds_each": 600.0,
}


def figures(metrics: dict, split: str = "test") -> dict[str, float]:
    fk, ik = metrics["fk"][split], metrics["ik"][split]
    return {
        "fk_position_median_mm": fk["position_error_mm"]["median"],
        "fk_position_p95_mm": fk["position_error_mm"]["p95"],
        "fk_position_max_mm": fk["position_error_mm"]["max"],
        "fk_orientation_median_deg": fk["orientation_error_deg"]["median"],
        "fk_orientation_p95_deg": fk["orientation_error_deg"]["p95"],
        "fk_seed_mae": fk["seed_mae"],
        "ik_fk_of_ik_position_median_mm": ik["fk_of_ik_position_error_mm"]["median"],
        "ik_fk_of_ik_position_p95_mm": ik["fk_of_ik_position_error_mm"]["p95"],
        "ik_fk_of_ik_orientation_median_deg": ik["fk_of_ik_orientation_error_deg"]["median"],
        "ik_joint_error_median_deg": ik["joint_error_deg"]["median"],
        "ik_seed_mae": ik["seed_mae"],
    }


def run_one(name: str, splits: Path, work: Path, train_overrides: dict) -> dict:
    base = load_params(ROOT / "params.yaml").raw
    raw = {**base, "train": {**base["train"], **train_overrides}}
    params = params_from_dict(raw, base_dir=ROOT)
    models = work / name / "models"
    start = time.perf_counter()
    cards = train_models(splits, params, models, device="cpu")
    wall = time.perf_counter() - start
    metrics = evaluate_models(models, splits, params, work / name / "eval")
    return {
        "train_wall_seconds": round(wall, 1),
        "fk_train_seconds": cards["fk"]["training"]["seconds"],
        "ik_train_seconds": cards["ik"]["training"]["seconds"],
        "fk_epochs_run": cards["fk"]["training"]["epochs_run"],
        "ik_epochs_run": cards["ik"]["training"]["epochs_run"],
        "fk_parameters": cards["fk"]["parameters"],
        "ik_parameters": cards["ik"]["parameters"],
        "recipe_fk": cards["fk"]["recipe"],
        "recipe_ik": cards["ik"]["recipe"],
        "architecture_fk": cards["fk"]["architecture"],
        "onnx_vs_torch_max_abs_diff": {k: cards[k]["onnx_vs_torch_max_abs_diff"] for k in ("fk", "ik")},
        "onnx_vs_torch_float32_max_abs_diff": {k: cards[k]["onnx_vs_torch_float32_max_abs_diff"] for k in ("fk", "ik")},
        "test": figures(metrics),
        "val": figures(metrics, "val"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-train", type=int, default=40_000)
    parser.add_argument("--n-val", type=int, default=5_000)
    parser.add_argument("--n-test", type=int, default=5_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="small data and few epochs (smoke run)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "models.json")
    parser.add_argument("--keep", type=Path, help="keep the splits, models and evaluations in this folder")
    args = parser.parse_args()

    from pipeline.geometry.robot import load_robot

    robot = load_robot(ROOT / "robots" / "hex7bot_left.yaml")
    n = (2000, 500, 500) if args.quick else (args.n_train, args.n_val, args.n_test)
    default_overrides: dict = {"synth_samples": 0}
    seed_overrides: dict = {"synth_samples": 0, "architecture": "seed"}
    if args.quick:
        default_overrides.update(epochs=10, ik_epochs=10)
        seed_overrides.update(seed_recipe={"epochs": 3})
    with tempfile.TemporaryDirectory(prefix="armpipe-bench-models-") as tmp:
        work = args.keep if args.keep else Path(tmp)
        write_synth_splits(work / "splits", robot, *n, seed=args.seed)
        print(f"data: {n[0]}/{n[1]}/{n[2]} random-joint FK samples of {robot.name}", flush=True)
        runs = {}
        for name, overrides in (("default", default_overrides), ("seed", seed_overrides)):
            print(f"training {name} ...", flush=True)
            runs[name] = run_one(name, work / "splits", work, overrides)
            print(f"  {name}: {json.dumps(runs[name]['test'])}", flush=True)

    default, seed = runs["default"]["test"], runs["seed"]["test"]
    ratios = {k: (seed[k] / default[k]) if default[k] else None for k in default if not k.endswith("seed_mae")}
    ratios["fk_seed_mae"] = seed["fk_seed_mae"] / default["fk_seed_mae"]
    ratios["ik_seed_mae"] = seed["ik_seed_mae"] / default["ik_seed_mae"]
    longest = max(runs["default"]["fk_train_seconds"], runs["default"]["ik_train_seconds"])
    checks = {
        "fk_position_median_mm": default["fk_position_median_mm"] <= TARGETS["fk_position_median_mm"],
        "fk_position_p95_mm": default["fk_position_p95_mm"] <= TARGETS["fk_position_p95_mm"],
        "fk_orientation_median_deg": default["fk_orientation_median_deg"] <= TARGETS["fk_orientation_median_deg"],
        "ik_fk_of_ik_position_median_mm": default["ik_fk_of_ik_position_median_mm"]
        <= TARGETS["ik_fk_of_ik_position_median_mm"],
        "ik_fk_of_ik_position_p95_mm": default["ik_fk_of_ik_position_p95_mm"] <= TARGETS["ik_fk_of_ik_position_p95_mm"],
        "train_seconds_each": longest <= TARGETS["train_seconds_each"],
    }
    result = {
        "benchmark": "models",
        "quick": args.quick,
        "data": {"n_train": n[0], "n_val": n[1], "n_test": n[2], "seed": args.seed, "labels": "nominal FK"},
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch_threads": "train.threads (params.yaml)",
        },
        "targets": TARGETS,
        "runs": runs,
        "ratio_seed_over_default_test": ratios,
        "targets_met": checks,
        "all_targets_met": all(checks.values()),
    }
    if not args.quick:
        write_json_atomic(args.out, result)
    print()
    print(f"{'test split':34s} {'default':>10s} {'seed':>10s} {'seed/default':>13s}  target")
    for key in default:
        target = TARGETS.get(key)
        ratio = ratios.get(key)
        print(
            f"{key:34s} {default[key]:10.4g} {seed[key]:10.4g} {ratio if ratio is not None else float('nan'):13.1f}"
            f"  {'<= ' + format(target, 'g') if target else ''}"
        )
    print(
        f"training seconds: default FK {runs['default']['fk_train_seconds']}, IK {runs['default']['ik_train_seconds']};"
        f" seed FK {runs['seed']['fk_train_seconds']}, IK {runs['seed']['ik_train_seconds']} (target <= 600 each)"
    )
    print(f"targets met: {checks}")
    if not args.quick:
        print(f"wrote {args.out}")
    return 0 if all(checks.values()) or args.quick else 1


if __name__ == "__main__":
    raise SystemExit(main())
