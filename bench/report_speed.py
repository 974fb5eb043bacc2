"""How long the QA report takes: building it in-process for 1k, 10k and 100k sample rows, and the report stage of
a real ``armpipe -v run`` (the "pipeline.run.chain: report: N s" line) for the recordings given.

Run:
    .venv/bin/python bench/report_speed.py
    .venv/bin/python bench/report_speed.py --recordings /tmp/armpipe-bench/bench-fixed-1s-*.mcap \
        /tmp/armpipe-bench/bench-short-30s-*.mcap [--baseline /path/to/other/checkout]

Prints seconds per build (best of 2) and the ratios 10k / target and 100k / 1k; with ``--recordings``, the
report stage's wall seconds (its log line) and CPU seconds per recording (best of ``--repeats`` runs, each a
fresh process with ``--skip-train``),
and with ``--baseline`` the same for another checkout's ``pipeline`` package (e.g. ``git archive`` of an older
commit unpacked somewhere), run alternately with this one so both see the same machine load. The load average
is printed with each figure: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # report_fakes: the report tests' fake inputs

TARGET_S = 3.0
STAGE = re.compile(r"pipeline\.run\.chain: report: ([0-9.]+) s")
CPU = re.compile(r"report_speed: report cpu ([0-9.]+) s")
# The command: armpipe's CLI, with the report stage's function wrapped to print the CPU seconds it used (on a
# shared machine the wall time also counts waiting for a core; the CPU time mostly does not).
RUNNER = """
import sys, time
import pipeline.report.qa_files as o
inner = o.write_qa
def write_qa(*a, **k):
    start = time.process_time()
    try:
        return inner(*a, **k)
    finally:
        print(f"report_speed: report cpu {time.process_time() - start:.3f} s", file=sys.stderr)
o.write_qa = write_qa
from pipeline.cli import main
main()
"""


def seconds_to_build(rows: int, repeats: int = 2) -> float:
    from report_fakes import fake_crops, fake_samples, fake_summary

    from pipeline.report import build_report, select_contact_sheet_frames

    per_recording = rows // 4
    samples = fake_samples({f"session_{k}": per_recording for k in range(4)}, frozen_joint_6=True)
    summary = fake_summary(samples)
    crops = fake_crops(samples, select_contact_sheet_frames(samples))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        build_report(samples, summary, crops)
        best = min(best, time.perf_counter() - start)
    return best


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def stage_seconds(recording: Path, checkout: Path | None) -> tuple[float, float]:
    """Wall and CPU seconds of the report stage of one ``armpipe -v run REC --skip-train`` in a fresh process
    (``checkout``: run that tree's ``pipeline`` package with its own params.yaml instead of this one's)."""
    env = dict(os.environ)
    if checkout is not None:
        env["PYTHONPATH"] = str(checkout)
    with tempfile.TemporaryDirectory(prefix="report-speed-") as out:
        command = [sys.executable, "-c", RUNNER, "-v", "run", str(recording)]
        command += ["--params", str((checkout or ROOT) / "params.yaml"), "--out", out, "--skip-train"]
        proc = subprocess.run(command, capture_output=True, text=True, env=env, cwd=checkout or ROOT, check=False)
    found, cpu = STAGE.search(proc.stdout + proc.stderr), CPU.search(proc.stderr)
    if proc.returncode != 0 or found is None or cpu is None:
        raise SystemExit(f"{recording}: armpipe run failed (exit {proc.returncode}): {proc.stderr[-400:]}")
    return float(found.group(1)), float(cpu.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recordings", nargs="*", type=Path, default=[])
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout to time alongside")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-build", action="store_true", help="skip the in-process builds")
    args = parser.parse_args()
    if not args.no_build:
        seconds_to_build(400, repeats=1)  # warm up imports
        timings = {rows: seconds_to_build(rows) for rows in (1_000, 10_000, 100_000)}
        for rows, seconds in timings.items():
            print(f"{rows:>7} rows: {seconds:.2f} s  ({load()})")
        print(f"10k rows / target {TARGET_S:.0f} s: {timings[10_000] / TARGET_S:.2f}")
        print(f"100k rows / 1k rows: {timings[100_000] / timings[1_000]:.2f}")
    trees: list[tuple[str, Path | None]] = [("this checkout", None)]
    if args.baseline is not None:
        trees.append((f"baseline {args.baseline}", args.baseline.resolve()))
    for recording in args.recordings:
        wall = {name: float("inf") for name, _ in trees}
        cpu = dict(wall)
        for _ in range(args.repeats):
            for name, tree in trees:
                w, c = stage_seconds(recording, tree)
                wall[name], cpu[name] = min(wall[name], w), min(cpu[name], c)
        for name, _ in trees:
            print(
                f"report stage, {recording.name}, {name}: {wall[name]:.2f} s wall, {cpu[name]:.2f} s CPU "
                f"(best of {args.repeats}; {load()})"
            )


if __name__ == "__main__":
    main()
