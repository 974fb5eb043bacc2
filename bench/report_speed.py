"""How long the QA report takes to build, against its target (< 3 s for 10k rows), and how it scales with rows.

Run: .venv/bin/python bench/report_speed.py
Prints seconds per build for 1k, 10k and 100k sample rows and the ratios 10k / target and 100k / 1k (the cost is
mostly per figure, so the latter should stay small).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_report import fake_crops, fake_samples, fake_summary

from pipeline.report import build_report, select_contact_sheet_frames

TARGET_S = 3.0


def seconds_to_build(rows: int, repeats: int = 2) -> float:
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


def main() -> None:
    seconds_to_build(400, repeats=1)  # warm up imports and font cache
    timings = {rows: seconds_to_build(rows) for rows in (1_000, 10_000, 100_000)}
    for rows, seconds in timings.items():
        print(f"{rows:>7} rows: {seconds:.2f} s")
    print(f"10k rows / target {TARGET_S:.0f} s: {timings[10_000] / TARGET_S:.2f}")
    print(f"100k rows / 1k rows: {timings[100_000] / timings[1_000]:.2f}")


if __name__ == "__main__":
    main()
