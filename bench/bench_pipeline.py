"""End-to-end speed and memory: ingest -> gate vs raw message iteration and vs a naive user script.

Run:  .venv/bin/python bench/bench_pipeline.py         # full: 60 s, and 30 s vs 120 s (~3 min, +2 to simulate)
      .venv/bin/python bench/bench_pipeline.py --quick # smoke: 10 s recordings, 5 s vs 20 s (~1 min)
      .venv/bin/python bench/bench_pipeline.py --clean # delete the cached recordings and stop

Recordings come from the simulator (640x480 RGB-D at 30 Hz with joint states, camera_info, /tf_static
and the online node's points) and are cached in ``--workdir`` (default: <tmp>/armpipe-bench) under a
name that hashes their SimConfig and the simulator's source, so a rerun reuses them (a 60 s raw zstd
MCAP is ~1.2 GB, the full set ~6.5 GB):
  raw     zstd MCAP, rgb8 color + 16UC1 depth       (the main case; its raw iteration is the I/O limit)
  jpeg    zstd MCAP, JPEG CompressedImage color + 16UC1 depth
  bag     ROS 1 bag, lz4 chunks, rgb8 + 16UC1
  short / long   raw zstd MCAPs of 30 s and 120 s   (memory and time against recording length)

Each measurement runs in a fresh child process (imports first, not timed) and reports its wall and
CPU seconds (its threads and any worker processes it started) and its peak RSS (VmHWM: the child's own
high-water mark, not its parent's; worker processes not included). Kinds:
  mcap-raw      mcap's reader, iter_messages() in log-time order, no decoding (mcap's default: no CRC check)
  mcap-raw-crc  the same with validate_crcs=True (armpipe's reader checks chunk CRCs too)
  armpipe-raw   pipeline.readers.open_recording().raw_messages(), no decoding
  rosbags-raw   rosbags' AnyReader.messages(), no deserialisation (the bag's I/O limit)
  pipeline      pipeline.run.recording.process_recording(): ingest -> sync -> locate -> gate, threads=2
  batch-2       pipeline.run.chain.process_batch() of the recording and a twin (a symlink): two worker
                processes, one recording each, as `armpipe run` does for a batch (process start included)
  naive         bench/naive_script.py's process(): what a user writes (rosbags, cv2 HSV, per-frame FK)
Every kind runs ``--repeats`` times, interleaved; the table shows the best (least disturbed) pass.
frames/s counts color frames. Ratios and the issue's targets are printed and written with everything
else to bench/results/pipeline.json (--quick: <workdir>/pipeline-quick.json). The machine is shared:
the JSON also records the load average and how much a second process actually gained (``machine``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "bench" / "results" / "pipeline.json"
COLOR = "/camera/color/image_raw"
CACHE_PREFIX = "bench-"
# Bytes per second of recording (640x480, 30 Hz), to check the disk before writing: the lz4 bag is the largest.
BYTES_PER_S = {"mcap": 21e6, "bag": 40e6}
TARGET_RAW_RATIO = 0.8
TARGET_NAIVE_RATIO = 2.0
TARGET_PEAK_RSS_MB = 1000.0
TARGET_RSS_SPREAD = 0.10
TARGET_TIME_RATIO_PER_4X = 4.2  # for 4x the recording length


@dataclasses.dataclass(frozen=True)
class Case:
    label: str
    duration_s: float
    color_encoding: str = "rgb8"
    fmt: str = "mcap"
    seed: int = 11
    kinds: tuple[str, ...] = ("pipeline",)


def cases(quick: bool) -> list[Case]:
    main_s, short_s, long_s = (10.0, 5.0, 20.0) if quick else (60.0, 30.0, 120.0)
    return [
        Case("raw", main_s, kinds=("mcap-raw", "mcap-raw-crc", "armpipe-raw", "pipeline", "naive", "batch-2")),
        Case("jpeg", main_s, color_encoding="jpeg", kinds=("mcap-raw", "pipeline", "naive")),
        Case("bag", main_s, fmt="bag", kinds=("rosbags-raw", "pipeline", "naive")),
        Case("short", short_s, seed=12),
        Case("long", long_s, seed=12),
    ]


# -- recordings --------------------------------------------------------------------------------------
def _sim_config(case: Case):
    from pipeline.simulate import SimConfig

    return SimConfig(
        duration_s=case.duration_s, seed=case.seed, width=640, height=480, color_encoding=case.color_encoding,
        fmt=case.fmt,
    )  # fmt: skip


def _simulator_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted((ROOT / "pipeline" / "simulate").glob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def recording_path(case: Case, workdir: Path, simulator: str) -> Path:
    config = json.dumps(dataclasses.asdict(_sim_config(case)), sort_keys=True, default=str)
    key = hashlib.sha256((config + simulator).encode()).hexdigest()[:12]
    suffix = ".bag" if case.fmt == "bag" else ".mcap"
    return workdir / f"{CACHE_PREFIX}{case.label}-{case.duration_s:g}s-{key}{suffix}"


def ensure_recordings(all_cases: list[Case], workdir: Path) -> dict[str, Path]:
    """Each case's recording, written (atomically, by the simulator) unless cached."""
    from pipeline.simulate import simulate_session

    workdir.mkdir(parents=True, exist_ok=True)
    simulator = _simulator_digest()
    paths = {case.label: recording_path(case, workdir, simulator) for case in all_cases}
    missing = [case for case in all_cases if not paths[case.label].exists()]
    need = sum(case.duration_s * BYTES_PER_S["bag" if case.fmt == "bag" else "mcap"] for case in missing)
    free = shutil.disk_usage(workdir).free
    if need > free:
        raise SystemExit(f"bench: {workdir} has {free / 1e9:.1f} GB free, the recordings need ~{need / 1e9:.1f} GB")
    for case in missing:
        start = time.perf_counter()
        result = simulate_session(paths[case.label], _sim_config(case))
        size_mb = paths[case.label].stat().st_size / 1e6
        print(
            f"wrote {case.label}: {case.duration_s:g} s, {result.n_frames} frames, {size_mb:.0f} MB "
            f"in {time.perf_counter() - start:.0f} s",
            flush=True,
        )
    for case in all_cases:
        twin = twin_path(paths[case.label])
        if "batch-2" in case.kinds and not twin.is_symlink():
            twin.symlink_to(paths[case.label].name)
    return paths


def twin_path(path: Path) -> Path:
    """A second name for a recording (a symlink beside it), for a batch of two without a second file."""
    return path.with_name(f"{path.stem}-twin{path.suffix}")


def clean(workdir: Path) -> None:
    removed = 0
    for entry in sorted(workdir.glob(f"{CACHE_PREFIX}*")) if workdir.exists() else []:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()
        removed += 1
    print(f"removed {removed} cached files from {workdir}")


# -- one measurement, in a child process --------------------------------------------------------------
def _status_mb(field: str) -> float:
    """A /proc/self/status figure (VmRSS, VmHWM) in MB; VmHWM is this process's own peak RSS."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024 / 1e6
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


def _prepare(kind: str, path: Path):
    """Import what ``kind`` needs and return the function to time (it returns the color frame count)."""
    if kind in ("mcap-raw", "mcap-raw-crc"):
        from mcap.reader import make_reader

        def run() -> int:
            with path.open("rb") as stream:
                reader = make_reader(stream, validate_crcs=kind == "mcap-raw-crc")
                return sum(channel.topic == COLOR for _, channel, _ in reader.iter_messages())

        return run
    if kind == "armpipe-raw":
        from pipeline.readers import open_recording

        def run() -> int:
            with open_recording(path) as reader:
                return sum(topic == COLOR for topic, _, _ in reader.raw_messages())

        return run
    if kind == "rosbags-raw":
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)

        def run() -> int:
            with AnyReader([path], default_typestore=store) as reader:
                return sum(connection.topic == COLOR for connection, _, _ in reader.messages())

        return run
    if kind in ("pipeline", "batch-2"):
        import scipy.spatial.transform  # noqa: F401  (imported lazily by pipeline.geometry.transforms)

        import pipeline.sync.stamps  # noqa: F401  (imported lazily by ingest)
        from pipeline.params import load_params
        from pipeline.run.chain import process_batch
        from pipeline.run.recording import process_recording

        params = load_params(ROOT / "params.yaml")
        robot = params.load_robot()
        if kind == "pipeline":
            return lambda: len(process_recording(path, params, robot, threads=2).samples)
        paths = [path, twin_path(path)]
        return lambda: sum(len(r.samples) for r in process_batch(paths, params, robot))
    if kind == "naive":
        sys.path.insert(0, str(ROOT / "bench"))
        from naive_script import process

        return lambda: len(process(path))
    raise SystemExit(f"unknown kind {kind}")


def measure(kind: str, path: Path) -> dict[str, Any]:
    start = time.perf_counter()
    run = _prepare(kind, path)
    import_s = time.perf_counter() - start
    rss_ready = _status_mb("VmRSS")
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    start = time.perf_counter()
    frames = run()
    wall_s = time.perf_counter() - start
    after = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu_s = sum((a.ru_utime - b.ru_utime) + (a.ru_stime - b.ru_stime) for a, b in zip(after, usage, strict=True))
    return {
        "frames": frames,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "fps": frames / wall_s if wall_s else None,
        "import_s": import_s,
        "rss_ready_mb": rss_ready,
        "peak_rss_mb": _status_mb("VmHWM"),
    }


def measure_in_child(kind: str, path: Path) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--measure", kind, "--recording", str(path)],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"bench: {kind} on {path.name} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- the machine ---------------------------------------------------------------------------------------
def _spin(seconds: float) -> int:
    end, n = time.perf_counter() + seconds, 0
    while time.perf_counter() < end:
        n += 1
    return n


def parallel_gain() -> float:
    """Work two processes get done in 1 s relative to one: ~2.0 on two idle cores, ~1.0 when others load them."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [0.05, 0.05])
        one = pool.map(_spin, [1.0])[0]
        two = sum(pool.map(_spin, [1.0, 1.0]))
    return two / one if one else float("nan")


def machine(gain: float) -> dict[str, Any]:
    return {
        "cpus": os.cpu_count(),
        "loadavg": [round(x, 2) for x in os.getloadavg()],
        "parallel_gain": round(gain, 2),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


# -- the run -----------------------------------------------------------------------------------------
def best(passes: list[dict[str, Any]]) -> dict[str, Any]:
    """The pass with the least wall time, with the peak RSS of all passes and every pass's wall time."""
    chosen = dict(min(passes, key=lambda p: p["wall_s"]))
    chosen["peak_rss_mb"] = max(p["peak_rss_mb"] for p in passes)
    chosen["wall_s_passes"] = [round(p["wall_s"], 3) for p in passes]
    return chosen


PASS_RATIOS = {  # name -> (recording, kind, baseline kind): the same ratio within each pass (run back to back)
    "raw: pipeline / mcap-raw": ("raw", "pipeline", "mcap-raw"),
    "raw: pipeline / naive": ("raw", "pipeline", "naive"),
}


def ratios_by_pass(passes: dict[tuple[str, str], list[dict[str, Any]]]) -> dict[str, list[float]]:
    """The main ratios pass by pass: less exposed to load that changes between passes than best-of-each."""
    out = {}
    for name, (label, kind, baseline) in PASS_RATIOS.items():
        pairs = zip(passes[(label, kind)], passes[(label, baseline)], strict=True)
        out[name] = [round(run["fps"] / base["fps"], 3) for run, base in pairs]
    return out


def summarise(results: dict[str, dict[str, dict[str, Any]]], all_cases: list[Case]) -> dict[str, Any]:
    lengths = {case.label: case.duration_s for case in all_cases}
    fps = {(label, kind): r["fps"] for label, kinds in results.items() for kind, r in kinds.items()}
    ratios: dict[str, float] = {}
    for label in ("raw", "jpeg", "bag"):
        raw_kind = "rosbags-raw" if label == "bag" else "mcap-raw"
        ratios[f"{label}: pipeline / {raw_kind}"] = fps[(label, "pipeline")] / fps[(label, raw_kind)]
        ratios[f"{label}: pipeline / naive"] = fps[(label, "pipeline")] / fps[(label, "naive")]
    ratios["raw: pipeline / mcap-raw-crc"] = fps[("raw", "pipeline")] / fps[("raw", "mcap-raw-crc")]
    ratios["raw: pipeline / armpipe-raw"] = fps[("raw", "pipeline")] / fps[("raw", "armpipe-raw")]
    ratios["raw: armpipe-raw / mcap-raw"] = fps[("raw", "armpipe-raw")] / fps[("raw", "mcap-raw")]
    ratios["raw: batch-2 / mcap-raw"] = fps[("raw", "batch-2")] / fps[("raw", "mcap-raw")]
    short, long = results["short"]["pipeline"], results["long"]["pipeline"]
    length_ratio = lengths["long"] / lengths["short"]
    time_ratio = long["wall_s"] / short["wall_s"]
    rss_spread = abs(long["peak_rss_mb"] - short["peak_rss_mb"]) / short["peak_rss_mb"]
    peak = max(r["peak_rss_mb"] for kinds in results.values() for kind, r in kinds.items() if kind == "pipeline")
    time_target = TARGET_TIME_RATIO_PER_4X * length_ratio / 4.0
    raw_ratio, naive_ratio = ratios["raw: pipeline / mcap-raw"], ratios["raw: pipeline / naive"]
    targets = {
        "ingest->gate >= 0.8x raw mcap iteration (raw zstd MCAP)": (raw_ratio, TARGET_RAW_RATIO, True),
        ">= 2x the naive script (raw zstd MCAP)": (naive_ratio, TARGET_NAIVE_RATIO, True),
        "peak RSS < 1 GB (every pipeline run)": (peak, TARGET_PEAK_RSS_MB, False),
        f"peak RSS {lengths['short']:g} s vs {lengths['long']:g} s within 10 %": (rss_spread, TARGET_RSS_SPREAD, False),
        f"time {lengths['long']:g} s / {lengths['short']:g} s <= {time_target:.2f}": (time_ratio, time_target, False),
    }
    return {
        "ratios": {k: round(v, 3) for k, v in ratios.items()},
        "length": {
            "short_s": lengths["short"],
            "long_s": lengths["long"],
            "time_ratio": round(time_ratio, 3),
            "peak_rss_mb": [round(short["peak_rss_mb"], 1), round(long["peak_rss_mb"], 1)],
            "rss_spread": round(rss_spread, 3),
        },
        "targets": {
            name: {
                "value": round(value, 3),
                "target": target,
                "met": bool(value >= target if at_least else value <= target),
            }
            for name, (value, target, at_least) in targets.items()
        },
    }


def print_table(results: dict[str, dict[str, dict[str, Any]]], paths: dict[str, Path]) -> None:
    header = f"{'recording':<10} {'kind':<13} {'frames':>6} {'wall s':>7} {'cpu s':>7} {'frames/s':>9}"
    print(f"\n{header} {'peak RSS MB':>12}")
    for label, kinds in results.items():
        for kind, r in kinds.items():
            print(
                f"{label:<10} {kind:<13} {r['frames']:>6} {r['wall_s']:>7.2f} {r['cpu_s']:>7.2f} {r['fps']:>9.1f} "
                f"{r['peak_rss_mb']:>12.0f}"
            )
    print("(" + ", ".join(f"{label}: {p.name} {p.stat().st_size / 1e6:.0f} MB" for label, p in paths.items()) + ")")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s recordings, 5 s vs 20 s (a smoke run)")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "armpipe-bench")
    parser.add_argument("--clean", action="store_true", help="delete the cached recordings in --workdir and stop")
    parser.add_argument("--repeats", type=int, default=3, help="passes per measurement, interleaved (default 3)")
    parser.add_argument("--out", type=Path, help="JSON results (default bench/results/pipeline.json)")
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    parser.add_argument("--recording", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.recording)))
        return
    if args.clean:
        clean(args.workdir)
        return
    out = args.out or (args.workdir / "pipeline-quick.json" if args.quick else RESULTS)
    all_cases = cases(args.quick)
    started = time.perf_counter()
    paths = ensure_recordings(all_cases, args.workdir)
    gain_before = parallel_gain()
    machine_before = machine(gain_before)
    passes: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for attempt in range(args.repeats):
        for case in all_cases:
            for kind in case.kinds:
                r = measure_in_child(kind, paths[case.label])
                passes.setdefault((case.label, kind), []).append(r)
                print(
                    f"pass {attempt + 1}/{args.repeats} {case.label:<6} {kind:<13} {r['frames']:>5} frames "
                    f"{r['wall_s']:6.2f} s wall {r['cpu_s']:6.2f} s cpu {r['peak_rss_mb']:6.0f} MB",
                    flush=True,
                )
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for (label, kind), runs in passes.items():
        results.setdefault(label, {})[kind] = best(runs)
    summary = summarise(results, all_cases)
    print_table(results, paths)
    print("\nratios (frames/s over frames/s, best passes):")
    for name, value in summary["ratios"].items():
        print(f"  {name:<34} {value:6.2f}")
    summary["ratios_by_pass"] = ratios_by_pass(passes)
    for name, values in summary["ratios_by_pass"].items():
        print(f"  {name:<34} by pass: {', '.join(f'{v:.2f}' for v in values)}")
    print("targets:")
    for name, t in summary["targets"].items():
        print(f"  {'met ' if t['met'] else 'MISS'} {name}: {t['value']:.3f} (target {t['target']:g})")
    report = {
        "command": " ".join(["bench/bench_pipeline.py", *sys.argv[1:]]),
        "quick": args.quick,
        "repeats": args.repeats,
        "machine": {"before": machine_before, "after": machine(parallel_gain())},
        "recordings": {
            case.label: {
                **dataclasses.asdict(case),
                "file": paths[case.label].name,
                "size_mb": round(paths[case.label].stat().st_size / 1e6, 1),
            }
            for case in all_cases
        },
        "results": results,
        **summary,
        "elapsed_s": round(time.perf_counter() - started, 1),
    }
    from pipeline.io.atomic import write_json_atomic

    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, report)
    print(f"\nwrote {out} ({report['elapsed_s']:.0f} s)")


if __name__ == "__main__":
    main()
