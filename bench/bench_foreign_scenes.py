"""The whole command on recordings drawn by an independent renderer (tests/foreign_scenes.py), against truth.

For each scene variant: write the recording (cached in --work by scene name and the generator's source
hash), run ``armpipe run REC --params P --out O --skip-train`` as a process with a params file holding
only CONTRACT keys, and compare samples.parquet with the scene's truth:

- precision / recall of accepted frames, where a frame should be accepted when the LED is in view, not
  covered by a link, has valid depth and joint samples within sync.max_joint_gap_s; frames where that is
  a judgement call (a sliver of the LED covered, depth near depth.min_valid_fraction, the LED within 6 px
  of the frame's edge) are left out of both;
- the LED pixel error of accepted frames (median / p95 / max, px), and the 3-D error (mm) of the
  camera-derived world point against the true LED (the product's world is its own calibrated camera pose,
  so this includes the calibration's error);
- accepted frames whose LED is off the true LED by more than 5 px (on a glint, the cup, a cable ...).

    PYTHONPATH=$PWD .venv/bin/python bench/bench_foreign_scenes.py [--scenes a,b] [--work DIR] [--small]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.foreign_scenes import SCENES, at_test_size, contract_params, recording_name, score, write_scene  # noqa: E402


def generated(scene, work: Path) -> tuple[Path, pd.DataFrame]:
    """The scene's recording and truth, written once per generator version."""
    digest = hashlib.sha1((REPO / "tests" / "foreign_scenes.py").read_bytes() + repr(scene).encode()).hexdigest()[:10]
    folder = work / f"{scene.name}-{digest}"
    truth_file = folder / "truth.parquet"
    if truth_file.exists():
        rec = folder / recording_name(scene)
        truth = pd.read_parquet(truth_file)
        truth.attrs["distractors"] = json.loads((folder / "distractors.json").read_text())
        return rec, truth
    folder.mkdir(parents=True, exist_ok=True)
    rec, truth = write_scene(scene, folder)
    (folder / "distractors.json").write_text(json.dumps(truth.attrs["distractors"]))
    truth.to_parquet(truth_file)
    return rec, truth


def run_command(rec: Path, params: Path, out: Path) -> tuple[int, str]:
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "run",
        str(rec),
        "--params",
        str(params),
        "--out",
        str(out),
        "--skip-train",
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env, check=False)
    lines = [line for line in (done.stderr + done.stdout).splitlines() if not line.startswith("armpipe: stage")]
    return done.returncode, lines[-1] if lines else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--work", type=Path, default=Path("/tmp/armpipe_foreign_scenes"))
    ap.add_argument("--small", action="store_true", help="the scenes at 424x240 (as the tests draw them)")
    ap.add_argument("--json", type=Path, help="also write the table here")
    args = ap.parse_args()
    rows = []
    for name in args.scenes.split(","):
        scene = at_test_size(name) if args.small else SCENES[name]
        start = time.perf_counter()
        rec, truth = generated(scene, args.work)
        made = time.perf_counter() - start
        params = contract_params(scene, rec.parent)
        out = rec.parent / "run"
        rc, last = run_command(rec, params, out)
        if rc != 0:
            rows.append({"scene": name, "rc": rc, "error": last})
            print(f"{name}: armpipe run failed ({rc}): {last}", flush=True)
            continue
        samples = pd.read_parquet(out / "samples.parquet")
        row = {
            "scene": f"{name} {scene.width}x{scene.height} {scene.encoding} {scene.fmt}",
            **score(scene, samples, truth),
        }
        row["gen_s"] = round(made, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    table = pd.DataFrame(rows)
    with pd.option_context("display.width", 250, "display.max_columns", 30, "display.float_format", "{:.3f}".format):
        print(table.to_string(index=False))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
