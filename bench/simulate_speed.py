"""How fast `simulate_session` writes a session, against mcap's default zstd level (the baseline).

    .venv/bin/python bench/simulate_speed.py [--duration 20] [--width 640] [--height 480] [--color rgb8]

Prints seconds per run and the speed-up of level-1 chunk compression over the baseline (level 3).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pipeline.simulate.writers as writers
from pipeline.simulate import SimConfig, simulate_session


def _timed(out: Path, config: SimConfig, level: int) -> tuple[float, int]:
    writers.MCAP_ZSTD_LEVEL = level
    start = time.perf_counter()
    result = simulate_session(out, config)
    return time.perf_counter() - start, result.recording.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--color", default="rgb8")
    args = parser.parse_args()
    config = SimConfig(duration_s=args.duration, width=args.width, height=args.height, color_encoding=args.color)
    with tempfile.TemporaryDirectory() as tmp:
        base_s, base_bytes = _timed(Path(tmp) / "baseline.mcap", config, 3)
        ours_s, ours_bytes = _timed(Path(tmp) / "levelled.mcap", config, 1)
    print(f"{args.duration:.0f} s {args.width}x{args.height} {args.color} MCAP")
    print(f"baseline (zstd level 3): {base_s:6.2f} s  {base_bytes / 1e6:8.1f} MB")
    print(f"simulate (zstd level 1): {ours_s:6.2f} s  {ours_bytes / 1e6:8.1f} MB")
    ratio = ours_bytes / base_bytes
    print(f"speed-up {base_s / ours_s:.2f}x, size ratio {ratio:.2f}, {ours_s / args.duration:.2f} s per simulated s")


if __name__ == "__main__":
    main()
