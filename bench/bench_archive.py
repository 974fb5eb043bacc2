"""A growing archive (issue 24): what adding one recording costs, through ``armpipe run`` and ``dvc repro``.

Run:  .venv/bin/python bench/bench_archive.py            # 10 + 1 simulated 4 s sessions (640x480 rgb8)
      .venv/bin/python bench/bench_archive.py --quick    # 4 + 1 short ones (smoke)

Every figure is a whole command timed from the outside (wall time of the child process: interpreter, imports
and outputs included). ``armpipe run`` (``-v``, ``--skip-train``, one ``--out`` reused, so its cache is
OUT/.armpipe-cache):
  full        the N recordings, empty cache
  nothing     the same again: no per-recording work (its log line says "N of N recordings reused")
  one_alone   the new recording alone into a fresh --out, no cache: its per-recording pass (the ``timed``
              "ingest -> sync -> locate -> gate" line of -v) is "processing that one recording alone"
  incremental N + 1 recordings into the N's --out: target <= 1.5 x (one_alone's per-recording pass + nothing's
              whole command, the batch-level stages over all of them)
  fresh       N + 1 into a fresh --out, --no-cache: its samples and splits must equal incremental's, byte for byte
  detect      a detect threshold changed: every recording processed again ("0 of N+1 reused")
  gate        a gate threshold changed: none ("N+1 of N+1 reused")
``dvc repro split`` in a fresh DVC project over the same recordings (calibrate, gate and split are the
batch-level stages before training; train, evaluate and report follow split's outputs, unchanged by this
issue): full, nothing (``dvc status``: up to date), incremental after ``armpipe dvc-stages``, with ``dvc status``
before (the new recording's three stage instances and calibrate, gate) and after (up to date); its data/samples.parquet
and splits must equal ``armpipe run``'s (the fresh one, params.yaml's values). ``ratio`` is incremental over
(the new recording's three instances forced alone + calibrate, gate and split forced alone);
``ratio_with_noop_bookkeeping`` adds a no-op repro's time (DVC checking every stage instance, which grows with
the archive) to that budget. Results: bench/results/archive.json (--quick: a temporary folder's).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
COMPARED = ("samples.parquet", "splits/train.parquet", "splits/val.parquet", "splits/test.parquet")
STAGE_LINE = re.compile(r"ingest -> sync -> locate -> gate: ([0-9.]+) s")
REUSED_LINE = re.compile(r"(\d+) of (\d+) recordings reused from the cache, (\d+) to process")


LAST_PEAK_RSS_MB: list[float] = [0.0]  # the last child's own peak RSS (os.wait4), for armpipe_run


def sh(args: list[str], cwd: Path, env: dict[str, str] | None = None) -> tuple[float, str]:
    start = time.perf_counter()
    with tempfile.TemporaryFile() as out:
        proc = subprocess.Popen(args, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        out.seek(0)
        text = out.read().decode("utf-8", "replace")
    LAST_PEAK_RSS_MB[0] = usage.ru_maxrss / 1024  # kB on Linux
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}):\n{text}")
    return wall, text


def simulate(folder: Path, n: int, duration: float, size: tuple[int, int]) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        path = folder / f"session_{i:02d}.mcap"
        if not path.exists():
            sh([str(BIN / "armpipe"), "simulate", str(path), "--duration", str(duration), "--seed", str(100 + i),
                "--width", str(size[0]), "--height", str(size[1])], folder)  # fmt: skip
            path.with_name(path.stem + ".truth.parquet").unlink(missing_ok=True)
        out.append(path)
    return out


def armpipe_run(recs: Path, out: Path, params: Path, *extra: str) -> dict:
    wall, log = sh([str(BIN / "armpipe"), "-v", "run", str(recs), "--params", str(params), "--out", str(out),
                    "--skip-train", "--no-progress", *extra], recs.parent)  # fmt: skip
    stage = STAGE_LINE.search(log)
    reused = REUSED_LINE.search(log)
    return {
        "wall_s": round(wall, 3),
        "peak_rss_mb": round(LAST_PEAK_RSS_MB[0], 1),  # nothing: what the run holds of N cached recordings
        "per_recording_pass_s": float(stage.group(1)) if stage else None,
        "reused": None if reused is None else int(reused.group(1)),
        "processed": None if reused is None else int(reused.group(3)),
    }


def same(a: Path, b: Path) -> bool:
    return all((a / n).read_bytes() == (b / n).read_bytes() for n in COMPARED)


def params_with(base: Path, dest: Path, section: str, key: str, value) -> Path:
    import yaml

    data = yaml.safe_load(base.read_text())
    data[section][key] = value
    data["robot"] = str(ROOT / "robots" / Path(data["robot"]).name)
    dest.write_text(yaml.safe_dump(data, sort_keys=False))
    return dest


def dvc_part(work: Path, recs: list[Path], new: Path, run_out: Path) -> dict:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "DVC_NO_ANALYTICS": "1"}
    work.mkdir()
    for name in ("schemas", "robots", "plot_templates"):
        shutil.copytree(ROOT / name, work / name)
    for name in ("params.yaml", "dvc.yaml"):
        shutil.copy2(ROOT / name, work / name)
    shutil.copytree(ROOT / "pipeline", work / "pipeline", ignore=shutil.ignore_patterns("__pycache__"))
    (work / "recordings").mkdir()
    for r in recs:
        os.link(r, work / "recordings" / r.name)
    env["PYTHONPATH"] = str(work)
    for cmd in (["git", "init", "-q"], ["dvc", "init", "-q"], ["armpipe", "dvc-stages"]):
        sh(cmd, work, env)
    full, _ = sh(["dvc", "repro", "split"], work, env)
    nothing, out = sh(["dvc", "repro", "split"], work, env)
    _, status_nothing = sh(["dvc", "status", "--with-deps", "split"], work, env)
    os.link(new, work / "recordings" / new.name)
    sh(["armpipe", "dvc-stages"], work, env)
    _, before = sh(["dvc", "status", "--with-deps", "split"], work, env)
    incremental, log = sh(["dvc", "repro", "split"], work, env)
    _, after = sh(["dvc", "status", "--with-deps", "split"], work, env)

    def named(text: str) -> list[str]:
        return sorted(line[:-1] for line in text.splitlines() if line.endswith(":") and not line[0].isspace())

    ran = sorted(line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage '"))
    # the new recording's stage instances alone, then the batch-level ones over all, each forced
    one_alone, _ = sh(["dvc", "repro", "--force", "--single-item",
                       *(f"{s}@{new.stem}" for s in ("ingest", "sync", "locate"))], work, env)  # fmt: skip
    batch, _ = sh(["dvc", "repro", "--force", "--single-item", "calibrate", "gate", "split"], work, env)
    return {
        "full_s": round(full, 3),
        "nothing_s": round(nothing, 3),
        "nothing_ran": [line for line in out.splitlines() if line.startswith("Running stage")],
        "status_nothing": status_nothing.strip(),
        "status_before": named(before),
        "incremental_s": round(incremental, 3),
        "incremental_ran": ran,
        "status_after": after.strip(),
        "one_recording_stages_alone_s": round(one_alone, 3),
        "batch_level_stages_s": round(batch, 3),
        "ratio": round(incremental / (one_alone + batch), 3),
        # DVC's own bookkeeping (checking every stage instance: what a no-op repro costs) counted in the budget
        "ratio_with_noop_bookkeeping": round(incremental / (one_alone + batch + nothing), 3),
        "target_ratio": 1.5,
        "same_as_armpipe_run": same(work / "data", run_out),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workdir", type=Path, default=None, help="keep recordings here (default: a temporary folder)")
    ap.add_argument("--no-dvc", action="store_true")
    args = ap.parse_args()
    n, duration, size = (4, 2.0, (320, 240)) if args.quick else (10, 4.0, (640, 480))
    tmp = Path(tempfile.mkdtemp(prefix="bench-archive-"))
    work = args.workdir or tmp
    pool = simulate(work / f"pool-{n}-{duration}-{size[0]}", n + 1, duration, size)
    recs = tmp / "recordings"
    recs.mkdir()
    for r in pool[:n]:
        os.link(r, recs / r.name)
    params = params_with(ROOT / "params.yaml", tmp / "params.yaml", "gate", "allow_rmse", 0.025)
    out = tmp / "out"
    res: dict = {"command": "bench/bench_archive.py" + (" --quick" if args.quick else ""), "recordings": n,
                 "session": {"duration_s": duration, "size": list(size)}, "loadavg": os.getloadavg()}  # fmt: skip
    res["full"] = armpipe_run(recs, out, params)
    res["nothing"] = armpipe_run(recs, out, params)
    single = tmp / "single"
    single.mkdir()
    os.link(pool[n], single / pool[n].name)
    res["one_alone"] = armpipe_run(single, tmp / "out-single", params, "--no-cache")
    os.link(pool[n], recs / pool[n].name)
    res["incremental"] = armpipe_run(recs, out, params)
    res["fresh"] = armpipe_run(recs, tmp / "out-fresh", params, "--no-cache")
    res["identical_to_fresh"] = same(out, tmp / "out-fresh")
    budget = res["one_alone"]["per_recording_pass_s"] + res["nothing"]["wall_s"]
    res["incremental_budget_s"] = round(budget, 3)
    res["incremental_ratio"] = round(res["incremental"]["wall_s"] / budget, 3)
    detect = params_with(params, tmp / "detect.yaml", "detect", "min_confidence", 0.45)
    res["detect"] = armpipe_run(recs, out, detect)
    gate = params_with(params, tmp / "gate.yaml", "gate", "allow_rmse", 0.02)
    res["gate"] = armpipe_run(recs, out, gate)  # after detect's: a cache holding both params' entries
    if not args.no_dvc:
        res["dvc"] = dvc_part(tmp / "dvc", pool[:n], pool[n], tmp / "out-fresh")  # params.yaml's values
    res["loadavg_end"] = os.getloadavg()
    verdicts = {
        "nothing_new_does_no_per_recording_work": res["nothing"]["processed"] == 0,
        "one_new_processes_one": res["incremental"]["processed"] == 1,
        "incremental_within_1.5x": res["incremental_ratio"] <= 1.5,
        "identical_to_fresh": res["identical_to_fresh"],
        "detect_param_reprocesses_all": res["detect"]["processed"] == n + 1,
        "gate_param_reprocesses_none": res["gate"]["processed"] == 0,
    }
    if "dvc" in res:
        verdicts["dvc_incremental_within_1.5x"] = res["dvc"]["ratio"] <= 1.5
        verdicts["dvc_same_as_armpipe_run"] = res["dvc"]["same_as_armpipe_run"]
    res["verdicts"] = verdicts
    dest = (tmp / "archive-quick.json") if args.quick else ROOT / "bench/results/archive.json"
    dest.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(json.dumps(res, indent=2, sort_keys=True))
    print(f"written to {dest}")
    if not args.quick:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
