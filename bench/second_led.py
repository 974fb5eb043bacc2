"""The other arm's LED (issue 23 item 6): how often the pipeline takes a second LED for the tracked one.

Simulates sessions with ``armpipe simulate --second-led`` (and, with --clean-too, the same seeds without it),
runs ``armpipe run --skip-train`` on them and compares each frame's detection with the truth:

    PYTHONPATH=. .venv/bin/python bench/second_led.py --seeds 1 2 3 --duration 12 --work /tmp/second_led

``--hard``: hard scenes instead (``SceneEffects.hard()``, 320x240, JPEG q75, as tests/test_hard_scenes.py), simulated
through the Python API (the command has no option for them).

A detection is *on the second LED* when it is more than ON_OTHER_PX from the true LED pixel and nearer the
second LED than the true one. Printed per session: frames where both LEDs were drawn, detections on the second
LED (all / accepted), and the pixel error of accepted frames (median, p95, max).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ON_OTHER_PX = 3.0


def figures(samples: pd.DataFrame, truth: pd.DataFrame) -> dict:
    df = samples.merge(truth, on=["recording", "frame_index"], suffixes=("", "_truth"))
    du = df["led_u"] - df["led_u_truth"]
    dv = df["led_v"] - df["led_v_truth"]
    err = np.hypot(du, dv)
    to_second = np.hypot(df["led_u"] - df["second_led_u"], df["led_v"] - df["second_led_v"])
    found = df["led_u"].notna()
    on_second = found & (err > ON_OTHER_PX) & (to_second < err)
    accepted = df["status"] == "accepted"
    both = df["led_visible"] & df["second_led_visible"]
    acc_err = err[accepted].to_numpy()
    return {
        "frames": len(df),
        "both_drawn": int(both.sum()),
        "found": int(found.sum()),
        "accepted": int(accepted.sum()),
        "on_second": int(on_second.sum()),
        "on_second_accepted": int((on_second & accepted).sum()),
        "accepted_err_px": {
            "median": float(np.median(acc_err)) if acc_err.size else None,
            "p95": float(np.percentile(acc_err, 95)) if acc_err.size else None,
            "max": float(acc_err.max()) if acc_err.size else None,
        },
        "accepted_over_1px": int((acc_err > 1.0).sum()),
        "visible_not_found": int((df["led_visible"] & ~found).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/second_led"))
    ap.add_argument("--clean-too", action="store_true", help="also the same seeds without a second LED")
    ap.add_argument("--hard", action="store_true", help="hard scenes (SceneEffects.hard(), 320x240, JPEG q75)")
    args = ap.parse_args()
    exe = Path(sys.executable).with_name("armpipe")
    results = {}
    for second in [True, False] if args.clean_too else [True]:
        for seed in args.seeds:
            name = f"{'hard_' if args.hard else ''}{'second' if second else 'clean'}_{seed}"
            rec = args.work / "rec" / f"{name}.mcap"
            if not rec.exists() and args.hard:
                from pipeline.simulate import SceneEffects, SimConfig, simulate_session

                config = SimConfig.from_cli_options(
                    duration=args.duration, seed=seed, width=320, height=240, color="jpeg", second_led=second,
                    jpeg_quality=75, effects=SceneEffects.hard(),
                )  # fmt: skip
                simulate_session(rec, config)
            elif not rec.exists():
                cmd = [str(exe), "simulate", str(rec), "--seed", str(seed), "--duration", str(args.duration)]
                subprocess.run(cmd + (["--second-led"] if second else []), check=True)
            out = args.work / "run" / name
            subprocess.run([str(exe), "run", str(rec), "--params", "params.yaml", "--out", str(out), "--skip-train"],
                           check=True, stdout=subprocess.DEVNULL)  # fmt: skip
            samples = pd.read_parquet(out / "samples.parquet")
            truth = pd.read_parquet(rec.with_name(f"{name}.truth.parquet"))
            results[name] = figures(samples, truth)
            print(name, json.dumps(results[name]), flush=True)


if __name__ == "__main__":
    main()
