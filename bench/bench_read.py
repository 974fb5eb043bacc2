"""Reading speed and memory: raw iteration vs decoded color + depth frames, on one synthetic zstd MCAP.

Run:  .venv/bin/python bench/bench_read.py                 # 10 s of recording, under a minute
      .venv/bin/python bench/bench_read.py --duration 60   # the full figure (~1.3 GB file, a few minutes)

Writes a 640x480 rgb8 color + 16UC1 depth (30 Hz) + joint states (100 Hz) recording (dark, noisy,
compressible frames, zstd chunks) to a temporary folder, then measures, each phase in its own
process so that its peak RSS is its own:
  mcap-lib      mcap's SeekingReader.iter_messages() in log-time order (the library baseline)
  raw           open_recording().raw_messages()             (every topic, no decoding)
  raw-frames    open_recording().raw_messages([color, depth])
  decoded       open_recording().messages([color, depth]) + color_image / depth_image
  inspect       inspect_recording()
  truncated     open_recording().raw_messages() of a copy cut at 60 % (the sequential salvage path)
and prints wall and CPU seconds (best of --repeats passes), messages per wall second and per CPU second
(armpipe's reader decompresses on two threads, so the two differ), RSS sampled at 25/50/75/100 % of the
messages (flat means memory does not grow with recording length) and the ratio decoded / raw-frames
(target >= 0.8).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
JOINTS = "/left_arm/joint_states"
WIDTH, HEIGHT, FPS, JOINT_HZ = 640, 480, 30, 100
NS = 1_000_000_000


def write_recording(path: Path, duration_s: float, seed: int = 0) -> int:
    """A zstd MCAP (mcap Writer, 4 MiB chunks, CRCs) of ``duration_s``; returns its message count."""
    from mcap.writer import CompressionType, Writer

    from pipeline.readers._typestores import builtin_typestore

    store = builtin_typestore("cdr")
    types = store.types
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH]
    base_color = np.stack([xx * 40 // WIDTH, yy * 40 // HEIGHT, np.full_like(xx, 20)], axis=2).astype(np.uint8)
    base_depth = (800 + 400 * yy // HEIGHT).astype(np.uint16)

    def header(stamp: int) -> object:
        return types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS), frame_id="camera"
        )

    def image(stamp: int, encoding: str, pixels: np.ndarray) -> bytes:
        msg = types["sensor_msgs/msg/Image"](
            header=header(stamp), height=HEIGHT, width=WIDTH, encoding=encoding, is_bigendian=0,
            step=pixels.nbytes // HEIGHT, data=pixels.reshape(-1).view(np.uint8),
        )  # fmt: skip
        return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image"))

    events: list[tuple[int, str, object]] = []
    start = 1_700_000_000 * NS
    events += [(start + i * NS // JOINT_HZ + 1_000_000, JOINTS, i) for i in range(int(duration_s * JOINT_HZ))]
    events += [(start + i * NS // FPS + 30_000_000, COLOR, i) for i in range(int(duration_s * FPS))]
    events += [(start + i * NS // FPS + 32_000_000, DEPTH, i) for i in range(int(duration_s * FPS))]
    events.sort(key=lambda e: e[0])
    names = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "gripper"]
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="armpipe-bench")
        channels = {}
        for topic, msgtype in (
            (JOINTS, "sensor_msgs/msg/JointState"),
            (COLOR, "sensor_msgs/msg/Image"),
            (DEPTH, "sensor_msgs/msg/Image"),
        ):
            text = store.generate_msgdef(msgtype, ros_version=2)[0].encode()
            channels[topic] = writer.register_channel(topic, "cdr", writer.register_schema(msgtype, "ros2msg", text))
        for log_time, topic, index in events:
            stamp = log_time - (1_000_000 if topic == JOINTS else 30_000_000)
            if topic == COLOR:
                noise = rng.integers(0, 24, (HEIGHT, WIDTH, 3), dtype=np.uint8)
                data = image(stamp, "rgb8", base_color + noise)
            elif topic == DEPTH:
                noise = rng.integers(0, 64, (HEIGHT, WIDTH), dtype=np.uint16)
                depth = base_depth + noise
                depth[rng.random((HEIGHT, WIDTH)) < 0.05] = 0  # holes
                data = image(stamp, "16UC1", depth)
            else:
                msg = types["sensor_msgs/msg/JointState"](
                    header=header(stamp), name=names, position=np.sin(np.arange(7) + index / 100.0),
                    velocity=np.zeros(7), effort=np.zeros(7),
                )  # fmt: skip
                data = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            writer.add_message(channels[topic], log_time, data, log_time)
        writer.finish()
    return len(events)


# -- phases, each run in a child process ------------------------------------------------------------------
def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 1e6


def _iterate(items, total: int, per_item) -> tuple[int, int, list[float]]:
    """Consume ``items``, calling ``per_item`` on each; RSS sampled at each quarter of ``total``."""
    marks = {max(1, total * q // 4) for q in (1, 2, 3, 4)}
    samples, count, size = [], 0, 0
    for item in items:
        size += per_item(item)
        count += 1
        if count in marks:
            samples.append(round(_rss_mb(), 1))
    return count, size, samples


class PeakRss:
    """The process's highest RSS, sampled every few milliseconds by a thread (``ru_maxrss`` is not usable:
    a child process starts from its parent's high-water mark)."""

    def __init__(self, interval_s: float = 0.005) -> None:
        import threading

        self.peak_mb = _rss_mb()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, args=(interval_s,), daemon=True)
        self._thread.start()

    def _watch(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            self.peak_mb = max(self.peak_mb, _rss_mb())

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return max(self.peak_mb, _rss_mb())


def _one_pass(phase: str, path: Path, total_all: int, total_frames: int) -> tuple[int, int, list[float]]:
    from pipeline.commands.inspect import inspect_recording
    from pipeline.readers import open_recording
    from pipeline.readers.messages import color_image, depth_image

    if phase == "mcap-lib":
        from mcap.reader import make_reader

        with path.open("rb") as stream:
            return _iterate(make_reader(stream).iter_messages(), total_all, lambda item: len(item[2].data))
    if phase in ("raw", "truncated"):
        with open_recording(path) as rec:
            return _iterate(rec.raw_messages(), total_all, lambda item: len(item[2]))
    if phase == "raw-frames":
        with open_recording(path) as rec:
            return _iterate(rec.raw_messages([COLOR, DEPTH]), total_frames, lambda item: len(item[2]))
    if phase == "decoded":

        def decode(message) -> int:
            if message.topic == COLOR:
                return color_image(message.msg, message.msgtype).nbytes
            return depth_image(message.msg, message.msgtype)[0].nbytes

        with open_recording(path) as rec:
            return _iterate(rec.messages([COLOR, DEPTH]), total_frames, decode)
    if phase == "inspect":
        report = inspect_recording(path)
        return sum(t["count"] for t in report["topics"]), 0, [round(_rss_mb(), 1)]
    raise SystemExit(f"unknown phase {phase}")


def run_phase(phase: str, path: Path, repeats: int) -> dict:
    """The best of ``repeats`` passes (CPU time; the machine is shared), RSS from the first."""
    from pipeline.readers import open_recording

    with open_recording(path) as rec:
        topics = rec.topics()  # a truncated file is scanned here (its index is lost)
        total_all = sum(info.count for info in topics.values())
        total_frames = topics[COLOR].count + topics[DEPTH].count
    peak = PeakRss()
    best: dict = {}
    for attempt in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        count, size, rss = _one_pass(phase, path, total_all, total_frames)
        wall_s, cpu_s = time.perf_counter() - wall, time.process_time() - cpu
        if attempt == 0:
            best = {"phase": phase, "messages": count, "bytes": size, "rss_mb": rss, "wall_s": wall_s, "cpu_s": cpu_s}
        best["wall_s"], best["cpu_s"] = min(best["wall_s"], wall_s), min(best["cpu_s"], cpu_s)
    best["peak_rss_mb"] = peak.stop()
    return best


PHASES = ("mcap-lib", "raw", "raw-frames", "decoded", "inspect", "truncated")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of recording (default 10)")
    parser.add_argument("--keep", type=Path, help="write the recording here and keep it")
    parser.add_argument("--repeats", type=int, default=3, help="passes per phase, best CPU time kept (default 3)")
    parser.add_argument("--phase", choices=PHASES, help=argparse.SUPPRESS)
    parser.add_argument("--file", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.phase:
        print(json.dumps(run_phase(args.phase, args.file, args.repeats)))
        return

    with tempfile.TemporaryDirectory(prefix="armpipe-bench-") as tmp:
        path = args.keep or Path(tmp) / "bench.mcap"
        start = time.perf_counter()
        count = write_recording(path, args.duration)
        size_mb = path.stat().st_size / 1e6
        print(
            f"recording: {args.duration:g} s, {count} messages, {size_mb:.0f} MB zstd MCAP "
            f"(written in {time.perf_counter() - start:.1f} s)"
        )
        truncated = Path(tmp) / "truncated.mcap"
        with path.open("rb") as src, truncated.open("wb") as dst:
            shutil.copyfileobj(src, dst)
            dst.truncate(int(path.stat().st_size * 0.6))
        results = {}
        for phase in PHASES:
            source = truncated if phase == "truncated" else path
            out = subprocess.run(
                [sys.executable, __file__, "--phase", phase, "--file", str(source), "--repeats", str(args.repeats)],
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            results[phase] = json.loads(out.stdout.strip().splitlines()[-1])
        columns = f"{'phase':<11} {'messages':>8} {'wall s':>7} {'cpu s':>6} {'msg/s':>8} {'msg/cpu-s':>9} {'MB/s':>7}"
        print(f"{columns}  rss MB at 25/50/75/100 %  peak")
        for phase, r in results.items():
            rate = r["messages"] / r["wall_s"] if r["wall_s"] else float("nan")
            per_cpu = r["messages"] / r["cpu_s"] if r["cpu_s"] else float("nan")
            mb_s = r["bytes"] / 1e6 / r["wall_s"] if r["wall_s"] and r["bytes"] else float("nan")
            print(
                f"{phase:<11} {r['messages']:>8} {r['wall_s']:>7.2f} {r['cpu_s']:>6.2f} {rate:>8.0f} {per_cpu:>9.0f} "
                f"{mb_s:>7.0f}  {'/'.join(f'{v:.0f}' for v in r['rss_mb']):<25} {r['peak_rss_mb']:.0f}"
            )

        def ratio(a: str, b: str, figure: str) -> float:
            return (results[a]["messages"] / results[a][figure]) / (results[b]["messages"] / results[b][figure])

        print(
            f"decoded vs raw color+depth frames : {ratio('decoded', 'raw-frames', 'wall_s'):.2f} by wall time, "
            f"{ratio('decoded', 'raw-frames', 'cpu_s'):.2f} by CPU time (target >= 0.8)"
        )
        print(
            f"raw_messages vs mcap library      : {ratio('raw', 'mcap-lib', 'wall_s'):.2f} by wall time, "
            f"{ratio('raw', 'mcap-lib', 'cpu_s'):.2f} by CPU time (ours checks chunk CRCs and decompresses on two "
            "threads; the library on one, without CRC checks)"
        )
        inspect_cpu = results["inspect"]["cpu_s"] / results["raw"]["cpu_s"]
        print(f"inspect vs raw iteration          : {inspect_cpu:.2f}x the CPU time")


if __name__ == "__main__":
    main()
