"""Hard scenes (issue 12): the LED detector, its cross-frame checks and the sync, figure by figure per effect.

Run:  .venv/bin/python bench/bench_hard_scenes.py                  # ~1-2 min: seeds 1-6, 6 s each
      .venv/bin/python bench/bench_hard_scenes.py --seeds 1 2 --duration 4

Each seed is a 320x240 JPEG q75 session with every effect of ``SceneEffects.hard()`` (textured room and
bright table, saturating LED under auto-exposure 0.5-1.5x, 20 ms motion blur, the LED's reflection in the
table also while the LED is hidden, a gripper jaw over part of the LED, a static false LED, 0.5 mrad encoder
noise), run through detection, cross-frame checks, depth, the local-quadratic sync and the gate
(``tests/led_scenes.hard_scene``). Printed per effect against the issue's targets:
  all          unoccluded LED pixel error median / p95, LED 3D error median / p95, status recall per reason,
               accepted precision
  reflection   frames with the reflection in view (and with the LED hidden), reflections taken for the LED
  occlusion    occluded frames, share flagged led_occluded or led_not_found (too much hidden), those not
               found, the flagged ones' pixel error, unoccluded frames flagged
  blur         frames blurred over >= 1 px: pixel error p95
  exposure     gain <= 0.7 and >= 1.3: pixel error p95, share found
  edge         LED within 5 px of a background step of >= 30 levels: pixel error p95
  static       frames whose choice was a static false LED (rejected), false LEDs left on hidden frames
  sync         joints at image stamps, p99 of the worst joint against the encoder signal, linear and
               local_quadratic
  cost         detect_led per frame on these frames against the detector before issue 12 (same frames,
               same run; target <= 1.5x), and the LED tracker (what ingest runs) on the same frames in order
The detections come from the LED tracker over each scene's frames in order, as ingest runs it; with
``--compare-full`` every figure is also computed with detect_led's full-frame search of every frame and
printed beside it (issue 15: tracking must make no figure worse).
Results: bench/results/hard_scenes.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from bench_detect import BASELINE_COMMIT, BASELINE_MAX_RATIO, load_baseline_detect  # noqa: E402
from led_scenes import HARD_JPEG_QUALITY, HARD_SIZE, hard_figures, hard_scene, jpeg_round_trip  # noqa: E402

from pipeline.io.atomic import write_json_atomic  # noqa: E402
from pipeline.simulate import SimConfig  # noqa: E402
from pipeline.simulate.effects import SceneEffects  # noqa: E402
from pipeline.simulate.session import FrameRenderer, plan_session  # noqa: E402
from pipeline.sync.stamps import interpolate_joints  # noqa: E402
from pipeline.vision.detect import DetectParams, LedTracker, detect_led  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "hard_scenes.json"
# (figure, comparison, target) per effect; None: reported only.
TARGETS = {
    "all": [
        ("px_median", "<=", 0.1),
        ("px_p95", "<=", 0.3),
        ("xyz_median_mm", "<=", 1.0),
        ("xyz_p95_mm", "<=", 2.5),
        ("recall_led_not_found", ">=", 0.99),
        ("recall_depth_invalid", ">=", 0.99),
        ("recall_no_joint_state", ">=", 0.99),
        ("recall_rmse_above_gate", ">=", 0.99),
        ("recall_accepted", ">=", 0.99),
        ("accepted_precision", ">=", 0.99),
    ],
    "reflection": [
        ("reflection_frames", "", None),
        ("reflection_hidden_led_frames", "", None),
        ("reflection_taken", "<=", 0),
    ],
    "occlusion": [
        ("occluded_frames", "", None),
        ("occluded_flagged_share", ">=", 1.0),
        ("occluded_not_found", "", None),
        ("occluded_px_median", "", None),
        ("unoccluded_flagged", "", None),
    ],
    "blur": [("blur_frames", "", None), ("blur_px_p95", "<=", 0.3)],
    "exposure": [
        ("exposure_low_px_p95", "<=", 0.3),
        ("exposure_high_px_p95", "<=", 0.3),
        ("exposure_recall", ">=", 0.99),
    ],
    "edge": [("edge_frames", "", None), ("edge_px_p95", "<=", 0.3)],
    "static": [("static_false_rejected", "", None), ("false_led_on_hidden", "<=", 0), ("jumps", "", None)],
}


def _verdict(value: float, op: str, target: float | None) -> str:
    if target is None or not np.isfinite(value):
        return ""
    ok = value <= target if op == "<=" else value >= target
    return f"(target {op} {target}: {'ok' if ok else 'MISSED'})"


def sync_figures(seeds: list[int], duration_s: float, resolution_rad: float = 2 * np.pi / 4096) -> dict[str, float]:
    """p99 of the worst joint at image stamps against the encoder signal: 0.5 mrad noise at 50 Hz, on
    encoders of ``resolution_rad`` (12-bit by default; 0: Gaussian noise alone, as the issue's target)."""
    out: dict[str, list[float]] = {"linear": [], "local_quadratic": []}
    for seed in seeds:
        effects = SceneEffects(encoder_noise_rad=0.0005)
        config = SimConfig(
            duration_s=max(duration_s, 10.0),
            seed=seed,
            width=320,
            height=240,
            effects=effects,
            encoder_resolution_rad=resolution_rad,
        )
        plan = plan_session(config)
        chain = [plan.joint_names.index(name) for name in plan.robot.joint_names]
        truth = plan.truth[[f"encoder_joint_{i}" for i in range(1, 7)]].to_numpy()
        for method in out:
            joints, _gap, ok = interpolate_joints(
                plan.joint_stamp_ns,
                plan.joint_position[:, chain],
                plan.truth["stamp_ns"].to_numpy(),
                0.1,
                method=method,
            )
            out[method].extend(np.abs(joints - truth)[ok].max(axis=1))
    return {f"sync_p99_{m}_rad": float(np.percentile(v, 99)) for m, v in out.items()}


def cost_figures(seed: int, duration_s: float, repeats: int) -> dict[str, float]:
    """ms per frame of detect_led and of the baseline detector, the best of ``repeats`` passes."""
    width, height = HARD_SIZE
    config = SimConfig(duration_s=duration_s, seed=seed, width=width, height=height, effects=SceneEffects.hard())
    plan = plan_session(config)
    renderer = FrameRenderer(plan)
    frames = [jpeg_round_trip(renderer.color(i), HARD_JPEG_QUALITY) for i in range(plan.n_frames)]
    params = DetectParams()
    baseline = load_baseline_detect()
    best = {"detect_led": np.inf, "baseline_detector": np.inf, "tracker": np.inf}
    for _ in range(repeats):
        tracker = LedTracker(params)  # a fresh track each pass, the frames in order
        runs = (
            ("detect_led", lambda f: detect_led(f, params)),
            ("baseline_detector", baseline),
            ("tracker", tracker.detect),
        )
        for name, fn in runs:
            start = time.process_time()
            for frame in frames:
                fn(frame)
            best[name] = min(best[name], (time.process_time() - start) / len(frames))
    return {
        "cost_ms_detect_led": best["detect_led"] * 1e3,
        "cost_ms_baseline_detector": best["baseline_detector"] * 1e3,
        "cost_ratio": best["detect_led"] / best["baseline_detector"],
        "cost_ms_tracker": best["tracker"] * 1e3,
    }


def _finite(value: object) -> object:
    """The figures with NaN (a figure without frames, e.g. no rmse_above_gate frame on these seeds) as null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    parser.add_argument("--duration", type=float, default=6.0, help="seconds per scene")
    parser.add_argument("--repeats", type=int, default=3, help="passes for the cost figures (best counts)")
    parser.add_argument("--compare-full", action="store_true", help="also every figure with detect_led per frame")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    start = time.time()
    frames = pd.concat([hard_scene(seed, args.duration)[0] for seed in args.seeds], ignore_index=True)
    figures = hard_figures(frames)
    full: dict[str, float] = {}
    if args.compare_full:
        params = DetectParams()
        every = [hard_scene(seed, args.duration, detector=lambda f: detect_led(f, params))[0] for seed in args.seeds]
        full = hard_figures(pd.concat(every, ignore_index=True))
    figures.update(sync_figures(args.seeds[:3], args.duration))
    gaussian = sync_figures(args.seeds[:3], args.duration, resolution_rad=0.0)
    figures.update({k.replace("sync_p99", "sync_gaussian_p99"): v for k, v in gaussian.items()})
    figures.update(cost_figures(args.seeds[0], min(args.duration, 4.0), args.repeats))
    print(f"hard scenes: seeds {args.seeds}, {args.duration:g} s each, {HARD_SIZE[0]}x{HARD_SIZE[1]} JPEG q75")
    for effect, rows in TARGETS.items():
        print(f"[{effect}]")
        for name, op, target in rows:
            beside = f"  (full-frame search: {full[name]:.4f})" if name in full else ""
            print(f"  {name:30s} {figures[name]:10.4f} {_verdict(figures[name], op, target)}{beside}")
    print("[sync] 0.5 mrad Gaussian encoder noise + 12-bit quantisation, 50 Hz")
    for method in ("linear", "local_quadratic"):
        value = figures[f"sync_p99_{method}_rad"]
        print(f"  p99 {method:28s} {value:10.6f} {_verdict(value, '<=', 1e-3)}")
    print("[sync] 0.5 mrad Gaussian encoder noise alone (no quantisation), 50 Hz")
    for method in ("linear", "local_quadratic"):
        value = figures[f"sync_gaussian_p99_{method}_rad"]
        print(f"  p99 {method:28s} {value:10.6f} {_verdict(value, '<=', 1e-3)}")
    print(f"[cost] detect_led vs the detector at {BASELINE_COMMIT}, same frames, one OpenCV thread")
    print(
        f"  {figures['cost_ms_detect_led']:.3f} ms vs {figures['cost_ms_baseline_detector']:.3f} ms per frame: "
        f"x{figures['cost_ratio']:.2f} {_verdict(figures['cost_ratio'], '<=', BASELINE_MAX_RATIO)}"
    )
    print(f"  the LED tracker on the same frames in order: {figures['cost_ms_tracker']:.3f} ms per frame")
    if full:
        figures["full_frame_search"] = full  # type: ignore[assignment]
    figures["seeds"] = args.seeds  # type: ignore[assignment]
    figures["duration_s"] = args.duration
    write_json_atomic(RESULTS, _finite(figures))
    print(f"wrote {RESULTS.relative_to(ROOT)} in {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
