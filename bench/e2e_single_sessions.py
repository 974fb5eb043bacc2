"""One simulated session per batch, as a lab runs a single recording: CONTRACT-only params, wrong detections.

    python bench/e2e_single_sessions.py [OUT_DIR] [--seeds 40,41,...] [--duration S] [--json PATH]

Each seed is a 20 s 320x240 session of the simulator's default physics (servos that sit off their readings per
dwell, 4 ms servo lag, ringing, gravity sag; a perturbed arm, a /tf_static 4 mm / 0.5 deg off and a 30 ms camera
clock offset: ``e2e_calibrate.session_config``), processed alone with a params file that names only the CONTRACT's
keys. As ``e2e_calibrate.py --wrong``, 5 % of the usable frames get a wrong detection 5-20 mm off after the first
pass. Per session: what the calibration used (status, arm, the automatic gate), precision and recall of
``accepted`` against the simulator's truth (frames whose detection, depth and joints are right), the wrong
detections accepted, and the labels (FK of the synced joints through the arm used) against the true LED on the
accepted right frames after one rigid alignment (the world's gauge: the fit may move the base into the camera
pose). Totals over the seeds at the end; ``--json`` writes them.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

CONTRACT_ONLY = {
    "robot": "robots/hex7bot_left.yaml",
    "camera": {"world_to_camera_link": {"xyz": [0.0, 0.018, 0.435], "rpy": [0.0, 0.0, 0.0]}},
    "sync": {"max_joint_gap_s": 0.1},
    "gate": {"x_range": 1.0},
    "split": {"fractions": {"train": 0.8, "val": 0.1, "test": 0.1}, "seed": 42},
}


def aligned_error_mm(labels: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """|R labels + t - truth| (mm) after the least-squares rigid alignment (Kabsch)."""
    ca, cb = labels.mean(axis=0), truth.mean(axis=0)
    u, _, vt = np.linalg.svd((labels - ca).T @ (truth - cb))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = (u @ d @ vt).T
    return np.linalg.norm((labels - ca) @ rotation.T + cb - truth, axis=1) * 1000.0


def one_session(path: Path, out: Path, params: Any, robot: Any, rng: np.random.Generator) -> dict[str, Any]:
    from e2e_calibrate import as_dataframe, inject_wrong_detections

    from pipeline.calibration.fit import load_calibration
    from pipeline.io.tables import read_dataframe
    from pipeline.params import first_pass_params
    from pipeline.run.chain import calibrate_and_apply, process_batch

    (result,) = process_batch([path], first_pass_params(params), robot)
    truth_path = path.with_name(path.stem + ".truth.parquet")
    result, wrong, right = inject_wrong_detections(result, truth_path, rng)
    truth = read_dataframe(truth_path)
    (gated,) = calibrate_and_apply([result], params, robot, out / f"run_{path.stem}")
    adopted = load_calibration(out / f"run_{path.stem}").adopted
    samples = as_dataframe(gated.samples)
    accepted = samples["status"].to_numpy() == "accepted"
    good = accepted & right
    labels = samples[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy()[good]
    led = truth[["led_world_x", "led_world_y", "led_world_z"]].to_numpy()[good]
    error = aligned_error_mm(labels, led)
    return {
        "session": path.stem,
        "status": adopted["status"],
        "arm": adopted["arm"],
        "gate_mm": round(adopted["gate"]["allow_rmse_m"] * 1000.0, 2),
        "accepted": int(accepted.sum()),
        "right": int(right.sum()),
        "true_positive": int(good.sum()),
        "precision": round(float(right[accepted].mean()), 4),
        "recall": round(float(accepted[right].mean()), 4),
        "wrong_accepted": int(accepted[wrong].sum()),
        "wrong_injected": len(wrong),
        "label_error_mm_median": round(float(np.median(error)), 2),
        "label_error_mm_p95": round(float(np.percentile(error, 95)), 2),
    }


def main() -> None:
    from e2e_calibrate import session_config

    from pipeline.params import params_from_dict
    from pipeline.simulate.session import simulate_session

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, help="folder for the sessions and runs (default: a temp dir)")
    parser.add_argument("--seeds", default="40,41,42,43,44,45,46,47", help="comma-separated seeds")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per session")
    parser.add_argument("--json", type=Path, help="write the rows and totals here")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="e2e_single_"))
    out.mkdir(parents=True, exist_ok=True)
    params = params_from_dict(CONTRACT_ONLY, ROOT)
    robot = params.load_robot()
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        path = out / f"s{seed}_{args.duration:g}.mcap"
        if not path.exists():
            simulate_session(path, session_config(seed, args.duration, True, "default"))
        rows.append(one_session(path, out, params, robot, np.random.default_rng(7)))  # each its own draw
        print(json.dumps(rows[-1]), flush=True)
    tp = sum(r["true_positive"] for r in rows)
    totals = {
        "sessions": len(rows),
        "calibrated_arm": sum(r["arm"] == "calibrated" for r in rows),
        "precision": round(tp / sum(r["accepted"] for r in rows), 4),
        "recall": round(tp / sum(r["right"] for r in rows), 4),
        "recall_min": min(r["recall"] for r in rows),
        "wrong_accepted": sum(r["wrong_accepted"] for r in rows),
        "wrong_injected": sum(r["wrong_injected"] for r in rows),
        "label_error_mm_median_max": max(r["label_error_mm_median"] for r in rows),
    }
    print("totals:", json.dumps(totals))
    if args.json:
        command = "python bench/e2e_single_sessions.py " + " ".join(sys.argv[1:])
        args.json.write_text(json.dumps({"command": command, "sessions": rows, "totals": totals}, indent=1) + "\n")


if __name__ == "__main__":
    main()
