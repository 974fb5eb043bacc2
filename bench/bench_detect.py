"""LED detection speed: ms per frame of detect_led vs the NOTES.md baselines, one OpenCV thread.

Run:  .venv/bin/python bench/bench_detect.py              # ~20 s: 640x480 and 424x240, 60 frames each
      .venv/bin/python bench/bench_detect.py --frames 200 --repeats 7

Frames come from the simulator's renderer (pipeline.simulate.render): a dark noisy room, two dull red
objects and two glints, the LED present (radius as a session gives at that size) or hidden, raw and
after a JPEG q90 round trip. On the same frames, in the same run, the baselines of NOTES.md's table:
  hsv_cc       RGB->HSV + two inRange + connectedComponentsWithStats
  hsv_minmax   RGB->HSV + inRange + minMaxLoc
  rmax_minmax  R - max(G, B) + minMaxLoc              (the old node's brightest-red-pixel core)
  baseline_detector  detect_led as it was before issue 12 (pipeline/vision/detect.py at BASELINE_COMMIT, loaded
                     from git): the hard-scene work must stay within 1.5x of its cost per frame
Each figure is the best of ``--repeats`` passes over all frames (the machine is shared: the best pass
is the least disturbed one), in ms per frame, with detect_led's ratio to each baseline. The target is
<= 2 ms per 640x480 frame.

Tracking (issue 15): the frames above are independent, so the tracker cannot help there. On sequences, as
ingest sees them, the bench times LedTracker over the frames in order against detect_led on every frame
and against detect_led as it was before issue 15 (PRE_TRACKING_COMMIT, from git), same frames, same run,
and prints each one's pixel error against the simulator's truth and how many frames were tracked:
  session     a simulated 640x480 session (pipeline.simulate: the arm's moves and dwells, distractors)
  recording   with ``--recording REC.mcap``: its first ``--recording-frames`` color frames, against
              REC.truth.parquet beside it (e.g. /tmp/armpipe-bench/bench-short-30s-*.mcap)
The image path besides detection (``--recording``): what ingest keeps of a frame, the 32x32 crop and the
thumbnail, as before issue 15 (1/8 INTER_AREA over the whole frame, kept raw: 14 kB) and now (over every
2nd row, kept as JPEG), ms per frame and bytes kept per frame.
Results: bench/results/detect.json.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.io.atomic import write_json_atomic  # noqa: E402
from pipeline.simulate.render import Distractor, render_color  # noqa: E402
from pipeline.vision.detect import DetectParams, LedTracker, detect_led  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "detect.json"
SIZES = ((640, 480), (424, 240))
# pipeline/vision/detect.py before issue 12's hard-scene detector (its cost is the reference: <= 1.5x of it).
BASELINE_COMMIT = "bcb2323"
BASELINE_MAX_RATIO = 1.5
# pipeline/vision/detect.py before issue 15's tracking and speed-ups.
PRE_TRACKING_COMMIT = "7e01965"


def load_baseline_detect(commit: str = BASELINE_COMMIT) -> Callable[[np.ndarray], object]:
    """detect_led as of ``commit`` (source from git), with its own default params."""
    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{commit}:pipeline/vision/detect.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    name = f"baseline_detect_{commit}"
    module = types.ModuleType(name)
    module.__dict__["__name__"] = name
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, "baseline_detect.py", "exec"), module.__dict__)  # the source is our own git history
    params = module.DetectParams()
    return lambda rgb: module.detect_led(rgb, params)


def frames_for(width: int, height: int, n: int, rng: np.random.Generator) -> dict[str, list[np.ndarray]]:
    """Raw and JPEG-decoded frames: half with the LED, half with only the distractors."""
    scale = width / 640.0
    distractors = (
        Distractor("dull_red", 0.2 * width, 0.3 * height, 7.0 * scale),
        Distractor("dull_red", 0.8 * width, 0.7 * height, 6.0 * scale),
        Distractor("glint", 0.7 * width, 0.2 * height, 1.4 * scale),
        Distractor("glint", 0.3 * width, 0.8 * height, 1.2 * scale),
    )
    raw = []
    for i in range(n):
        led = (rng.uniform(0.35, 0.65) * width, rng.uniform(0.35, 0.65) * height) if i % 2 == 0 else None
        radius = max(0.0014 * 0.95 * width / rng.uniform(0.35, 0.8), 1.2)
        frame = render_color(width, height, led, rng, led_radius_px=radius, distractors=distractors)
        raw.append(np.ascontiguousarray(frame))  # row-major HxWx3, as a decoded message is
    jpeg = []
    for frame in raw:
        _ok, buf = cv2.imencode(".jpg", frame[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        jpeg.append(np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]))
    return {"raw": raw, "jpeg": jpeg}


def hsv_cc(rgb: np.ndarray) -> object:
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    core = cv2.inRange(hsv, (0, 0, 200), (180, 110, 255))
    red = cv2.inRange(hsv, (0, 120, 60), (10, 255, 255))
    return cv2.connectedComponentsWithStats(cv2.bitwise_or(core, red))


def hsv_minmax(rgb: np.ndarray) -> object:
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return cv2.minMaxLoc(hsv[:, :, 2], cv2.inRange(hsv, (0, 0, 200), (180, 110, 255)))


def rmax_minmax(rgb: np.ndarray) -> object:
    red, green, blue = cv2.split(rgb)
    return cv2.minMaxLoc(cv2.subtract(red, cv2.max(green, blue)))


def ms_per_frame(fn: Callable[[np.ndarray], object], frames: list[np.ndarray], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for frame in frames:
            fn(frame)
        best = min(best, (time.process_time() - start) / len(frames))
    return best * 1e3


def session_frames(seconds: float, seed: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """A simulated 640x480 session's color frames in order, with the truth (u, v) and visibility."""
    from pipeline.simulate.session import FrameRenderer, SimConfig, plan_session

    plan = plan_session(SimConfig(duration_s=seconds, seed=seed, width=640, height=480))
    renderer = FrameRenderer(plan)
    frames = [np.ascontiguousarray(renderer.color(i)) for i in range(plan.n_frames)]
    truth = plan.truth
    return frames, truth[["led_u", "led_v"]].to_numpy(), truth["led_visible"].to_numpy(bool)


def recording_frames(path: Path, n: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The first ``n`` color frames of a simulated recording, with its truth (REC.truth.parquet)."""
    import pandas as pd

    from pipeline.params import TopicsParams
    from pipeline.readers import messages as msgs
    from pipeline.readers import open_recording

    truth = pd.read_parquet(path.with_suffix(".truth.parquet")).set_index("stamp_ns")
    frames, stamps = [], []
    with open_recording(path) as reader:
        for message in reader.messages([TopicsParams().color]):
            frames.append(np.array(msgs.color_image(message.msg, message.msgtype)))
            stamps.append(msgs.header_stamp_ns(message.msg))
            if len(frames) >= n:
                break
    rows = truth.loc[stamps]
    return frames, rows[["led_u", "led_v"]].to_numpy(), rows["led_visible"].to_numpy(bool)


def tracking_figures(
    frames: list[np.ndarray], truth_uv: np.ndarray, visible: np.ndarray, repeats: int
) -> dict[str, float]:
    """ms per frame and pixel error against truth: the tracker, detect_led, detect_led before issue 15."""
    params = DetectParams()
    before = load_baseline_detect(PRE_TRACKING_COMMIT)
    runs: dict[str, Callable[[], list]] = {
        "tracker": lambda: [tracker.detect(f) for tracker in [LedTracker(params)] for f in frames],
        "detect_led": lambda: [detect_led(f, params) for f in frames],
        "before_issue15": lambda: [before(f) for f in frames],
    }
    out: dict[str, float] = {"frames": float(len(frames))}
    best = dict.fromkeys(runs, float("inf"))
    detections: dict[str, list] = {}
    for _ in range(repeats):  # interleaved, so a busy spell of the shared machine hits all three alike
        for name, run in runs.items():
            start = time.process_time()
            detections[name] = run()
            best[name] = min(best[name], (time.process_time() - start) / len(frames))
    for name, dets in detections.items():
        uv = np.array([(d.u, d.v) for d in dets], dtype=np.float64)
        err = np.hypot(*(uv - truth_uv).T)[visible]
        found = np.isfinite(err)
        out[f"{name}_ms"] = best[name] * 1e3
        out[f"{name}_px_median"] = float(np.median(err[found])) if found.any() else float("nan")
        out[f"{name}_px_p95"] = float(np.percentile(err[found], 95)) if found.any() else float("nan")
        out[f"{name}_found"] = float(found.mean()) if found.size else float("nan")
        out[f"{name}_false_found"] = float(np.isfinite(uv[~visible, 0]).sum())
    tracker = LedTracker(params)
    for frame in frames:
        tracker.detect(frame)
    out["tracked_share"] = tracker.tracked / len(frames)
    return out


def image_path_figures(frames: list[np.ndarray], repeats: int) -> dict[str, float]:
    """ms per frame and bytes kept per frame of the crop + thumbnail, before issue 15 and now."""
    from pipeline.ingest.evidence import CROP_PX, crop_from_image, encode_thumbnail, thumbnail_from_image

    def before(rgb: np.ndarray) -> int:
        thumb = cv2.resize(rgb, (rgb.shape[1] // 8, rgb.shape[0] // 8), interpolation=cv2.INTER_AREA)
        return len(crop_from_image(rgb, 300.4, 200.6, CROP_PX).tobytes()) + len(thumb.tobytes())

    def now(rgb: np.ndarray) -> int:
        thumb = encode_thumbnail(thumbnail_from_image(rgb))
        return len(crop_from_image(rgb, 300.4, 200.6, CROP_PX).tobytes()) + len(thumb)

    out: dict[str, float] = {}
    best = {"before": float("inf"), "now": float("inf")}
    for _ in range(repeats):
        for name, fn in (("before", before), ("now", now)):
            start = time.process_time()
            kept = sum(fn(f) for f in frames)
            best[name] = min(best[name], (time.process_time() - start) / len(frames))
            out[f"{name}_bytes_per_frame"] = kept / len(frames)
    for name, value in best.items():
        out[f"{name}_ms"] = value * 1e3
    return out


def print_tracking(label: str, row: dict[str, float]) -> None:
    print(f"{label}: {int(row['frames'])} frames in order, {row['tracked_share']:.0%} tracked in the window")
    for name in ("tracker", "detect_led", "before_issue15"):
        print(
            f"  {name:15s} {row[f'{name}_ms']:.3f} ms/frame  px median {row[f'{name}_px_median']:.4f} "
            f"p95 {row[f'{name}_px_p95']:.4f}  found {row[f'{name}_found']:.4f}  "
            f"found while hidden {int(row[f'{name}_false_found'])}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="frames per size (half with the LED)")
    parser.add_argument("--repeats", type=int, default=5, help="passes over the frames; the best counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--session-seconds", type=float, default=6.0, help="simulated session for tracking")
    parser.add_argument("--recording", type=Path, default=None, help="a simulated recording (with .truth.parquet)")
    parser.add_argument("--recording-frames", type=int, default=300)
    parser.add_argument("--skip-single", action="store_true", help="only the tracking sequences")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    params = DetectParams()
    rng = np.random.default_rng(args.seed)
    results: dict[str, object] = {"opencv": cv2.__version__, "threads": 1, "repeats": args.repeats, "sizes": {}}
    baselines = {
        "hsv_cc": hsv_cc,
        "hsv_minmax": hsv_minmax,
        "rmax_minmax": rmax_minmax,
        "baseline_detector": load_baseline_detect(),
    }
    results["tracking"] = {}
    frames, truth_uv, visible = session_frames(args.session_seconds, args.seed + 1)
    results["tracking"]["session"] = tracking_figures(frames, truth_uv, visible, args.repeats)  # type: ignore[index]
    print_tracking(f"session 640x480 {args.session_seconds:g} s", results["tracking"]["session"])  # type: ignore[index]
    if args.recording is not None:
        frames, truth_uv, visible = recording_frames(args.recording, args.recording_frames)
        row = tracking_figures(frames, truth_uv, visible, args.repeats)
        results["tracking"]["recording"] = {"path": str(args.recording), **row}  # type: ignore[index]
        print_tracking(f"recording {args.recording.name}", row)
        kept = image_path_figures(frames, args.repeats)
        results["image_path"] = kept
        print(
            f"crop + thumbnail: before issue 15 {kept['before_ms']:.3f} ms, {kept['before_bytes_per_frame']:.0f} B "
            f"kept per frame; now {kept['now_ms']:.3f} ms, {kept['now_bytes_per_frame']:.0f} B"
        )
    del frames
    if args.skip_single:
        write_json_atomic(RESULTS.with_name("detect_tracking.json"), results)
        print(f"wrote {RESULTS.with_name('detect_tracking.json').relative_to(ROOT)}")
        return
    for width, height in SIZES:
        sets = frames_for(width, height, args.frames, rng)
        entry: dict[str, object] = {"frames": args.frames}
        for name, frames in sets.items():
            detect_led(frames[0], params)  # warm up
            led_frames = frames[0::2]
            hidden_frames = frames[1::2]
            row = {
                "detect_led": ms_per_frame(lambda f: detect_led(f, params), frames, args.repeats),
                "detect_led_with_led": ms_per_frame(lambda f: detect_led(f, params), led_frames, args.repeats),
                "detect_led_led_hidden": ms_per_frame(lambda f: detect_led(f, params), hidden_frames, args.repeats),
            }
            for base, fn in baselines.items():
                row[base] = ms_per_frame(fn, frames, args.repeats)
            row["ratios"] = {base: row["detect_led"] / row[base] for base in baselines}
            entry[name] = row
            print(
                f"{width}x{height} {name:4s}  detect_led {row['detect_led']:.3f} ms "
                f"(LED {row['detect_led_with_led']:.3f}, hidden {row['detect_led_led_hidden']:.3f})  |  "
                + "  ".join(f"{base} {row[base]:.3f} ms (x{row['ratios'][base]:.2f})" for base in baselines)
            )
        results["sizes"][f"{width}x{height}"] = entry  # type: ignore[index]
    target = results["sizes"]["640x480"]["raw"]["detect_led"]  # type: ignore[index]
    results["target_ms_640x480"] = 2.0
    results["meets_target"] = bool(target <= 2.0)
    print(f"640x480 raw: {target:.3f} ms per frame (target <= 2 ms): {'ok' if target <= 2.0 else 'MISSED'}")
    worst = max(
        entry[name]["ratios"]["baseline_detector"]  # type: ignore[index]
        for entry in results["sizes"].values()  # type: ignore[union-attr]
        for name in ("raw", "jpeg")
    )
    results["baseline_commit"] = BASELINE_COMMIT
    results["worst_ratio_to_baseline_detector"] = worst
    verdict = "ok" if worst <= BASELINE_MAX_RATIO else "MISSED"
    print(f"cost vs the detector at {BASELINE_COMMIT}: worst x{worst:.2f} (target <= x{BASELINE_MAX_RATIO}): {verdict}")
    write_json_atomic(RESULTS, results)
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
