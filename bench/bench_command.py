"""The whole command as a user runs it: ``armpipe run REC --params params.yaml --out DIR --skip-train``.

Run:  .venv/bin/python bench/bench_command.py            # 30 s and 120 s recordings (+ a 1 s one), 2 passes
      .venv/bin/python bench/bench_command.py --quick    # smoke: 5 s and 20 s recordings (+ the 1 s one)

Every measurement is a child process timed from the outside (interpreter start, imports and outputs
included): wall time, user+sys CPU of the child, its threads and the worker processes it waited for
(``os.wait4``'s rusage) and its peak RSS (``ru_maxrss``: the largest of the process and its workers, each
counted alone), started through a small launcher so that this process's own memory does not count
(``run_child``). Kinds, on each recording:
  armpipe    ``armpipe -v run REC --params params.yaml --out DIR --skip-train`` (a fresh DIR each pass); the
             ``-v`` debug log's per-stage wall times (pipeline.run.chain ``timed``) split it into start-up
             (everything before and after the stages: interpreter, imports, params, exit), ingest -> gate,
             split and report
  mcap-raw   ``python -c`` with mcap.reader.make_reader(f).iter_messages(): every message, no decoding, no CRC
             check (mcap's default): what reading the file costs with mcap's own reader
  naive      ``python bench/naive_script.py REC``: rosbags + HSV threshold + brightest pixel, one thread
             (on the short recording: its target is there; ``--naive-long`` adds the long one)
  zstd-floor ``python -c``: every chunk decompressed on one thread, nothing parsed: the CPU floor of any
             reader of the file; the CPU per frame beyond it is printed beside the target's total
  batch      ``armpipe -v run`` of 4 copies of the 1 s recording at once: what each further recording of a
             batch adds (the per-recording constant the issue wants gone)
  armpipe-busy, mcap-raw-busy
             armpipe and mcap-raw on the long recording while another process spins on one core (issue 26:
             the raw ratio "also with one core taken by other work", against the raw read under the same
             load); ``--no-busy`` skips them
Kinds run interleaved (recording by recording, kind by kind), ``--repeats`` passes; the best (least
disturbed) pass of each is kept. Besides:
  fixed      ``armpipe -v run`` on a 1 s recording: its start-up + split + report is the fixed cost every
             recording of a batch pays; ``python -X importtime`` of ``import pipeline.cli`` and of that whole
             run split the imports by top-level package
  profile    one in-process pass of pipeline.run.recording.process_recording + combine + write_dataset + write_qa
             on the short recording, the CPU split into read / decode / detect / crops / sync+gate / other /
             outputs: ``time.thread_time`` around the decode, detect and crop calls (wrapped in this process
             only; the pipeline is not edited), ``time.process_time`` around the stages, and the read as a
             separate pass of the pipeline's own reader over the same topics (its loader threads decompress,
             so only the whole process's CPU counts them)
Recordings are bench/bench_pipeline.py's (the same simulator configs and cache: ``--workdir``). Ratios
against the issue-15 and issue-26 targets (the whole command on 1 s <= 0.5 s wall; CPU per frame <= 1.5x
mcap raw iteration's on the long recording) are printed and written to bench/results/command.json (--quick:
<workdir>/command-quick.json). The machine is shared: the JSON records the load average.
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
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))

import bench_pipeline as bp  # noqa: E402  (bench/ is not a package)

RESULTS = BENCH / "results" / "command.json"
PARAMS = ROOT / "params.yaml"
KINDS = ("armpipe", "mcap-raw", "naive")
STAGES = ("ingest -> sync -> locate -> gate", "calibrate", "split", "report")
TARGET_RAW_RATIO = 1.2  # 120 s: the command's frame rate over mcap's raw iteration's
TARGET_NAIVE_RATIO = 2.0  # 30 s
TARGET_FIXED_S = 0.5
TARGET_CPU_MS_PER_FRAME = 1.5  # ingest -> gate (issue 15's; issue 26 replaced it by the ratio below)
TARGET_CPU_VS_RAW = 1.5  # issue 26: the command's CPU per frame over mcap raw iteration's, long recording
TARGET_COMMAND_1S_S = 0.5  # issue 26: the whole command on a 1 s recording, wall
TARGET_PEAK_RSS_MB = 1000.0
TARGET_RSS_SPREAD = 0.10
TARGET_TIME_RATIO_PER_4X = 4.2
TARGET_IDS = (
    "raw_ratio",
    "raw_ratio_busy",
    "naive_ratio",
    "fixed_cost_s",
    "command_1s_s",
    "cpu_ms_per_frame",
    "cpu_vs_raw",
    "peak_rss_mb",
    "rss_spread",
    "time_ratio",
)
BUSY = "-busy"  # a kind's suffix: measured while a spinning process takes one core (issue 26: "with one core taken")
SPINNER = "while True: pass"
MCAP_RAW = (
    "import sys\n"
    "from mcap.reader import make_reader\n"
    "with open(sys.argv[1], 'rb') as f:\n"
    "    n = sum(c.topic == sys.argv[2] for _, c, _ in make_reader(f).iter_messages())\n"
    "print(n)\n"
)
# Decompressing every chunk of the file on one thread, nothing else (no parsing, no CRC): the CPU floor of
# any reader of a zstd MCAP, which the CPU per frame is compared against.
ZSTD_FLOOR = (
    "import os, sys, zstandard\n"
    "from mcap.reader import make_reader\n"
    "f = open(sys.argv[1], 'rb')\n"
    "summary = make_reader(f).get_summary()\n"
    "dctx = zstandard.ZstdDecompressor()\n"
    "total = 0\n"
    "for index in summary.chunk_indexes:\n"
    "    record = memoryview(os.pread(f.fileno(), index.chunk_length, index.chunk_start_offset))[9:]\n"
    "    pos = 28 + 4 + int.from_bytes(record[28:32], 'little')\n"
    "    size = int.from_bytes(record[pos : pos + 8], 'little')\n"
    "    data = record[pos + 8 : pos + 8 + size]\n"
    "    compression = bytes(record[32 : pos]).decode()\n"
    "    assert compression == 'zstd', compression\n"
    "    total += len(dctx.decompress(data, max_output_size=index.uncompressed_size))\n"
    "print(total)\n"
)
BATCH_SIZE = 4  # copies of the 1 s recording in one ``armpipe run``: the per-recording constant
_STAGE_LINE = re.compile(r"pipeline\.run\.chain: (.+?): ([0-9.]+) s\s*$")
_IMPORT_LINE = re.compile(r"^import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)\s*$")


def cases(quick: bool) -> dict[str, bp.Case]:
    """The 1 s recording for the fixed cost and the short / long pair (bench_pipeline's seed-12 files)."""
    short_s, long_s = (5.0, 20.0) if quick else (30.0, 120.0)
    return {
        "fixed": bp.Case("fixed", 1.0, seed=12),
        "short": bp.Case("short", short_s, seed=12),
        "long": bp.Case("long", long_s, seed=12),
    }


# -- one child process, timed from the outside ----------------------------------------------------------
# A small launcher between this process and the measured one: a child started straight from a large
# process inherits that process's memory high-water mark (exec keeps the pre-exec peak in ru_maxrss; with
# vfork it is this process's own), so a 30 MB reader would show this process's 200+ MB. The launcher (a
# bare ``python -I -S``, ~10 MB) forks and execs the command and writes its own child's figures.
_LAUNCH = (
    "import json, os, sys, time\n"
    "start = time.perf_counter()\n"
    "pid = os.fork()\n"
    "if pid == 0:\n"
    "    os.execvp(sys.argv[2], sys.argv[2:])\n"
    "_, status, ru = os.wait4(pid, 0)\n"
    "wall_s = time.perf_counter() - start\n"
    "with open(sys.argv[1], 'w') as f:\n"
    "    json.dump({'wall_s': wall_s, 'cpu_s': ru.ru_utime + ru.ru_stime, 'maxrss_kb': ru.ru_maxrss}, f)\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n"
)


def run_child(argv: list[str], cwd: Path = ROOT) -> dict[str, Any]:
    """Run ``argv`` to its end: wall, user+sys CPU (the process and what it waited for: its worker processes;
    threads are the process's own) and peak RSS (``ru_maxrss``, through the launcher above)."""
    with (
        tempfile.TemporaryFile("w+") as out,
        tempfile.TemporaryFile("w+") as err,
        tempfile.TemporaryDirectory(prefix="armpipe-command-") as tmp,
    ):
        figures = Path(tmp) / "rusage.json"
        proc = subprocess.run(
            [sys.executable, "-I", "-S", "-c", _LAUNCH, str(figures), *argv], cwd=cwd, stdout=out, stderr=err
        )
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
        if proc.returncode != 0 or not figures.exists():
            raise SystemExit(f"bench: {' '.join(argv)} exited {proc.returncode}:\n{stderr[-3000:]}")
        usage = json.loads(figures.read_text())
    return {
        "wall_s": usage["wall_s"],
        "cpu_s": usage["cpu_s"],
        "peak_rss_mb": usage["maxrss_kb"] * 1024 / 1e6,
        "stdout": stdout,
        "stderr": stderr,
    }


CLI_MAIN = "from pipeline.cli import main; main()"


def armpipe_args(path: Path, out_dir: Path, params: Path = PARAMS) -> list[str]:
    """The command's arguments after ``armpipe``."""
    return ["-v", "run", str(path), "--params", str(params), "--out", str(out_dir), "--skip-train"]


def armpipe_argv(path: Path, out_dir: Path, params: Path = PARAMS) -> list[str]:
    """The installed ``armpipe`` script beside this interpreter (else ``python -c`` of its entry point)."""
    exe = Path(sys.executable).with_name("armpipe")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c", CLI_MAIN]
    return [*cmd, *armpipe_args(path, out_dir, params)]


def stage_times(log: str) -> dict[str, float]:
    """The per-stage wall seconds of ``armpipe -v``'s debug log (pipeline.run.chain ``timed``)."""
    out: dict[str, float] = {}
    for line in log.splitlines():
        match = _STAGE_LINE.search(line)
        if match and match.group(1) in STAGES:
            out[match.group(1)] = out.get(match.group(1), 0.0) + float(match.group(2))
    return out


def measure(kind: str, path: Path, frames: int) -> dict[str, Any]:
    """One pass of ``kind`` on ``path`` as a child process (frames: the recording's color frames); ``kind +
    BUSY``: the same while another process spins on one core (it runs from before the start to after the end)."""
    if kind.endswith(BUSY):
        spinner = subprocess.Popen([sys.executable, "-c", SPINNER])
        try:
            time.sleep(0.2)  # scheduled and spinning before the measured process starts
            return measure(kind[: -len(BUSY)], path, frames)
        finally:
            spinner.kill()
            spinner.wait()
    if kind == "armpipe":
        with tempfile.TemporaryDirectory(prefix="armpipe-command-") as tmp:
            r = run_child(armpipe_argv(path, Path(tmp) / "out"))
        stages = stage_times(r["stderr"])
        if "ingest -> sync -> locate -> gate" not in stages:
            raise SystemExit(f"bench: no per-stage times in armpipe -v's log:\n{r['stderr'][-2000:]}")
        r["stages_s"] = {k: round(v, 3) for k, v in stages.items()}
        r["startup_s"] = round(r["wall_s"] - sum(stages.values()), 3)
        r["fixed_s"] = round(r["wall_s"] - stages["ingest -> sync -> locate -> gate"], 3)
    elif kind == "mcap-raw":
        r = run_child([sys.executable, "-c", MCAP_RAW, str(path), bp.COLOR])
        if int(r["stdout"].split()[-1]) != frames:
            raise SystemExit(f"bench: mcap-raw read {r['stdout'].strip()} color frames of {path}, not {frames}")
    elif kind == "zstd-floor":
        r = run_child([sys.executable, "-c", ZSTD_FLOOR, str(path)])
    elif kind == "batch":
        with tempfile.TemporaryDirectory(prefix="armpipe-command-") as tmp:
            links = []
            for i in range(BATCH_SIZE):  # copies: a batch takes a file once, by its resolved path
                link = Path(tmp) / f"{path.stem}-copy{i}{path.suffix}"
                shutil.copyfile(path, link)
                links.append(link)
            exe = Path(sys.executable).with_name("armpipe")
            cmd = [str(exe)] if exe.exists() else [sys.executable, "-c", CLI_MAIN]
            argv = [*cmd, "-v", "run", *map(str, links), "--params", str(PARAMS), "--out", str(Path(tmp) / "out")]
            r = run_child([*argv, "--skip-train"])
        frames *= BATCH_SIZE
    elif kind == "naive":
        r = run_child([sys.executable, str(BENCH / "naive_script.py"), str(path)])
        if not r["stdout"].strip().startswith(f"{frames} frames"):
            raise SystemExit(f"bench: naive_script on {path}: {r['stdout'].strip()!r}, expected {frames} frames")
    else:
        raise SystemExit(f"unknown kind {kind}")
    del r["stdout"], r["stderr"]
    r["frames"] = frames
    r["fps"] = frames / r["wall_s"]
    r["cpu_ms_per_frame"] = 1e3 * r["cpu_s"] / frames
    return r


def color_frames(path: Path) -> int:
    """The recording's color frame count, from the MCAP summary (no message is read)."""
    from mcap.reader import make_reader

    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None, f"{path}: no MCAP summary"
    ids = [cid for cid, channel in summary.channels.items() if channel.topic == bp.COLOR]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)


# -- imports -------------------------------------------------------------------------------------------
def import_times(log: str, top: int = 12) -> dict[str, Any]:
    """``-X importtime`` lines: total, self time by top-level package, and the largest cumulative imports."""
    by_package: dict[str, int] = defaultdict(int)
    cumulative: list[tuple[int, str]] = []
    total_us = 0
    for line in log.splitlines():
        match = _IMPORT_LINE.match(line)
        if not match:
            continue
        self_us, cum_us, indent, name = int(match.group(1)), int(match.group(2)), match.group(3), match.group(4)
        total_us += self_us
        by_package[name.split(".")[0]] += self_us
        if len(indent) <= 1:  # imported by the script itself, not by another module
            cumulative.append((cum_us, name))
    packages = sorted(by_package.items(), key=lambda kv: -kv[1])[:top]
    return {
        "total_s": round(total_us / 1e6, 3),
        "self_s_by_package": {name: round(us / 1e6, 3) for name, us in packages},
        "top_level_cumulative_s": {name: round(us / 1e6, 3) for us, name in sorted(cumulative)[::-1][:top]},
    }


def fixed_cost(path: Path) -> dict[str, Any]:
    """``import pipeline.cli`` and a whole 1 s run under ``-X importtime``, split by package."""
    cli = run_child([sys.executable, "-X", "importtime", "-c", "import pipeline.cli"])
    with tempfile.TemporaryDirectory(prefix="armpipe-command-") as tmp:
        args = armpipe_args(path, Path(tmp) / "out")
        run = run_child([sys.executable, "-X", "importtime", "-c", CLI_MAIN, *args])
    return {
        "import_pipeline_cli": {"wall_s": round(cli["wall_s"], 3), **import_times(cli["stderr"])},
        "run_1s_imports": {"wall_s": round(run["wall_s"], 3), **import_times(run["stderr"])},
    }


# -- the in-process profile ----------------------------------------------------------------------------
class _Clock:
    """Per-key CPU seconds from wrapped calls, on whichever thread they run (``time.thread_time``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._lock = threading.Lock()

    def wrap(self, owner: Any, name: str, key: str) -> None:
        func: Callable[..., Any] = getattr(owner, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.thread_time()
            try:
                return func(*args, **kwargs)
            finally:
                spent = time.thread_time() - start
                with self._lock:
                    self.seconds[key] += spent

        setattr(owner, name, timed)


class _ThreadCPU:
    """CPU seconds per thread, grouped by name (``armpipe-chunk``, ``armpipe-detect``, ``MainThread``, ...), of
    the threads that run between ``start`` and ``stop``: each thread's ``/proc/self/task/<tid>/stat`` utime +
    stime, sampled every 20 ms while it lives (a thread that lives less than that may be missed: it is counted
    in the process's CPU, not here). Linux only; elsewhere empty."""

    def __init__(self) -> None:
        self.tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self.last: dict[tuple[int, str], float] = {}
        self.base: dict[tuple[int, str], float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="bench-sampler", daemon=True)

    def _cpu(self, tid: int | None) -> float | None:
        try:
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return None
        return (int(fields[11]) + int(fields[12])) / self.tick

    def _read(self) -> dict[tuple[int, str], float]:
        out = {}
        for t in threading.enumerate():
            cpu = self._cpu(t.native_id)
            if cpu is not None and t.name != "bench-sampler":
                out[(t.native_id or 0, t.name)] = cpu
        return out

    def _sample(self) -> None:
        while not self._stop.wait(0.02):
            self.last.update(self._read())

    def start(self) -> None:
        self.base = self._read()
        self._thread.start()

    def stop(self) -> dict[str, float]:
        self.last.update(self._read())
        self._stop.set()
        self._thread.join()
        groups: dict[str, float] = defaultdict(float)
        for key, cpu in self.last.items():
            groups[re.sub(r"_\d+$", "", key[1])] += cpu - self.base.get(key, 0.0)
        return dict(sorted(groups.items(), key=lambda kv: -kv[1]))


def profile(path: Path, warmup: Path | None = None, params_path: Path = PARAMS) -> dict[str, Any]:
    """CPU seconds of one in-process pass, split by part (see the module docstring); call in a child.

    ``warmup``: a (short) recording processed first, untimed, so that the read pass is not charged the
    imports and first calls. The outputs are timed cold (their imports included), as a run pays them; then
    the report is written a second time (warm) under cProfile to split its CPU by pipeline function
    (cumulative; cProfile's per-call overhead inflates them: a ranking, not the report's cost).
    """
    import cProfile
    import pstats

    import pipeline.ingest.single_pass as ingest
    import pipeline.stages.recording as recording
    from pipeline.params import load_params
    from pipeline.readers import open_recording
    from pipeline.report.qa_files import write_qa
    from pipeline.run.recording import process_recording
    from pipeline.split.trajectories import write_dataset
    from pipeline.stages.batch import combine

    params = load_params(params_path)
    robot = params.load_robot()
    if warmup is not None:  # the lazy imports and first-call costs of ingest -> gate, untimed
        process_recording(warmup, params, robot, threads=2)
    clock = _Clock()
    clock.wrap(ingest.msgs, "color_image", "decode")
    clock.wrap(ingest.msgs, "depth_image", "decode")
    clock.wrap(ingest.LedTracker, "detect", "detect")  # a function set on the class: still a method
    clock.wrap(ingest, "crop_from_image", "crops")
    clock.wrap(ingest, "thumbnail_from_image", "crops")
    clock.wrap(ingest, "encode_thumbnail", "crops")
    for name in ("sync_stage", "locate_stage", "gate_stage", "recording_summary", "frame_evidence"):
        clock.wrap(recording, name, "sync+gate")

    start = time.process_time()
    with open_recording(path) as reader:
        wanted = [name for name in params.topics.roles().values() if name in reader.topics()]
        read_messages = sum(1 for _ in reader.messages(wanted))
    read_s = time.process_time() - start

    start = time.process_time()
    threads = _ThreadCPU()
    threads.start()
    result = process_recording(path, params, robot, threads=2)
    by_thread = threads.stop()
    ingest_to_gate_s = time.process_time() - start
    frames = len(result.samples)
    with tempfile.TemporaryDirectory(prefix="armpipe-profile-") as tmp:
        out = Path(tmp)
        start = time.process_time()
        outcome = combine([result], params)
        write_dataset(outcome.samples, out)
        split_s = time.process_time() - start
        start = time.process_time()
        write_qa(out / "qa", outcome.samples, outcome.summary, outcome.evidence, params, None, [])
        report_s = time.process_time() - start
        profiler = cProfile.Profile(time.process_time)  # CPU, not wall: the machine is shared
        profiler.runcall(
            write_qa, out / "qa-profiled", outcome.samples, outcome.summary, outcome.evidence, params, None, []
        )
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    in_report = [
        (ct, f"{Path(file).stem}.{func}")
        for (file, _, func), (_, _, _, ct, _) in stats.items()
        if f"{os.sep}pipeline{os.sep}" in file and func != "write_qa"
    ]
    report_functions = {name: round(ct, 3) for ct, name in sorted(in_report, reverse=True)[:10]}
    parts = {"read": read_s, **{k: clock.seconds[k] for k in ("decode", "detect", "crops", "sync+gate")}}
    parts["other"] = ingest_to_gate_s - sum(parts.values())
    parts["outputs"] = split_s + report_s
    return {
        "frames": frames,
        "read_messages": read_messages,
        "cpu_s": {"ingest->gate": ingest_to_gate_s, "split": split_s, "report": report_s, **parts},
        "cpu_ms_per_frame": {k: 1e3 * v / frames for k, v in {"ingest->gate": ingest_to_gate_s, **parts}.items()},
        "report_cumulative_s_by_function": report_functions,
        # ingest -> gate's CPU by thread: the GIL-free chunk decompression (armpipe-chunk) and image pool
        # (armpipe-decode: thumbnails) beside the GIL-bound message loop (MainThread), reading thread
        # (armpipe-read: the log-time merge, deserialisation) and detection thread (armpipe-detect)
        "ingest_cpu_s_by_thread": {k: round(v, 3) for k, v in by_thread.items()},
    }


def profile_in_child(path: Path, warmup: Path | None = None) -> dict[str, Any]:
    extra = ["--warmup", str(warmup)] if warmup is not None else []
    r = run_child([sys.executable, str(Path(__file__).resolve()), "--profile", str(path), *extra])
    out = json.loads(r["stdout"].strip().splitlines()[-1])
    out["peak_rss_mb"] = r["peak_rss_mb"]
    return out


# -- the run -------------------------------------------------------------------------------------------
def summarise(results: dict[str, dict[str, dict[str, Any]]], lengths: dict[str, float], cpu_ms: float) -> dict:
    """Ratios and the issue's targets from the best passes (and the profile's CPU per frame)."""
    short, long, fixed = results["short"], results["long"], results["fixed"]["armpipe"]
    raw_ratio = long["armpipe"]["fps"] / long["mcap-raw"]["fps"]
    naive_ratio = short["armpipe"]["fps"] / short["naive"]["fps"]
    time_ratio = long["armpipe"]["wall_s"] / short["armpipe"]["wall_s"]
    rss = [short["armpipe"]["peak_rss_mb"], long["armpipe"]["peak_rss_mb"]]
    spread = abs(rss[1] - rss[0]) / rss[0]
    length_ratio = lengths["long"] / lengths["short"]
    time_target = TARGET_TIME_RATIO_PER_4X * length_ratio / 4.0
    s, lg = f"{lengths['short']:g} s", f"{lengths['long']:g} s"
    batch = results["fixed"].get("batch")
    # a batch of BATCH_SIZE 1 s recordings against one: what each further recording adds, beyond its frames
    per_recording_s = (batch["wall_s"] - fixed["wall_s"]) / (BATCH_SIZE - 1) if batch else float("nan")
    floor = short.get("zstd-floor")
    floor_ms = 1e3 * floor["cpu_s"] / short["armpipe"]["frames"] if floor else float("nan")
    nan = float("nan")
    cpu_vs_raw = long["armpipe"]["cpu_s"] / long["mcap-raw"]["cpu_s"] if "cpu_s" in long["mcap-raw"] else nan
    busy = ("armpipe" + BUSY, "mcap-raw" + BUSY)
    raw_busy = long[busy[0]]["fps"] / long[busy[1]]["fps"] if all(k in long for k in busy) else nan
    targets = {  # id -> (what, value, target, at least)
        "raw_ratio": (f"{lg}: armpipe run >= 1.2x mcap raw iteration's rate", raw_ratio, TARGET_RAW_RATIO, True),
        "raw_ratio_busy": (
            f"{lg}, one core taken by a spinning process: >= 1.2x mcap raw under the same load",
            raw_busy,
            TARGET_RAW_RATIO,
            True,
        ),
        "naive_ratio": (f"{s}: armpipe run >= 2x the naive script", naive_ratio, TARGET_NAIVE_RATIO, True),
        "fixed_cost_s": (
            "fixed cost (1 s recording: start-up + split + report) <= 0.5 s",
            fixed["fixed_s"],
            TARGET_FIXED_S,
            False,
        ),
        "command_1s_s": (
            "the whole command on a 1 s recording <= 0.5 s wall",
            fixed["wall_s"],
            TARGET_COMMAND_1S_S,
            False,
        ),
        "cpu_ms_per_frame": ("CPU per frame ingest->gate <= 1.5 ms", cpu_ms, TARGET_CPU_MS_PER_FRAME, False),
        "cpu_vs_raw": (
            f"{lg}: the command's CPU (user + sys) per frame <= 1.5x mcap raw iteration's",
            cpu_vs_raw,
            TARGET_CPU_VS_RAW,
            False,
        ),
        "peak_rss_mb": ("peak RSS < 1 GB", max(rss), TARGET_PEAK_RSS_MB, False),
        "rss_spread": (f"peak RSS {s} vs {lg} within 10 %", spread, TARGET_RSS_SPREAD, False),
        "time_ratio": (f"time {lg} / {s} <= {time_target:.2f}", time_ratio, time_target, False),
    }
    return {
        "ratios": {
            f"{lg}: armpipe / mcap-raw (frames/s)": round(raw_ratio, 3),
            f"{lg}, one core busy: armpipe / mcap-raw (frames/s)": _rounded(raw_busy),
            f"{lg}: armpipe / mcap-raw (CPU s per frame)": _rounded(cpu_vs_raw),
            f"{s}: armpipe / mcap-raw (frames/s)": round(short["armpipe"]["fps"] / short["mcap-raw"]["fps"], 3),
            f"{s}: armpipe / naive (frames/s)": round(naive_ratio, 3),
            f"time {lg} / {s}": round(time_ratio, 3),
            f"{s}: zstd decompression alone, CPU ms per frame (the floor)": round(floor_ms, 3),
            f"{s}: CPU ms per frame ingest->gate beyond decompression": round(cpu_ms - floor_ms, 3),
            f"1 s recordings: wall s each further one adds in a batch of {BATCH_SIZE}": round(per_recording_s, 3),
            **(
                {f"{lg}: armpipe / naive (frames/s)": round(long["armpipe"]["fps"] / long["naive"]["fps"], 3)}
                if "naive" in long
                else {}
            ),
        },
        "targets": {
            key: {"what": what, "value": _rounded(v), "target": t, "met": bool(v >= t if at_least else v <= t)}
            # (a NaN value: not measured in this run, never met; null in the JSON)
            for key, (what, v, t, at_least) in targets.items()
        },
    }


def _rounded(value: float) -> float | None:
    """``value`` to 3 decimals; None for NaN (a figure this run did not measure: JSON has no NaN)."""
    return None if value != value else round(value, 3)


def kinds_for(label: str, naive_long: bool = False, busy: bool = True) -> tuple[str, ...]:
    """What runs on each recording: the targets need armpipe everywhere, naive on the short one, mcap-raw on
    the long one (mcap-raw on the short one too: it is cheap), and on the long one both again with one core
    taken (``busy``)."""
    if label == "fixed":
        return ("armpipe", "batch")
    busy_kinds = ("armpipe" + BUSY, "mcap-raw" + BUSY) if busy else ()
    if label == "long" and not naive_long:
        return ("armpipe", "mcap-raw", "zstd-floor", *busy_kinds)
    if label == "long":
        return (*KINDS, "zstd-floor", *busy_kinds)
    return (*KINDS, "zstd-floor")


def run_passes(
    paths: dict[str, Path], frames: dict[str, int], repeats: int, naive_long: bool = False, busy: bool = True
) -> dict[str, dict[str, list[dict]]]:
    passes: dict[str, dict[str, list[dict]]] = {label: defaultdict(list) for label in paths}
    for attempt in range(repeats):
        for label, path in paths.items():
            for kind in kinds_for(label, naive_long, busy):
                r = measure(kind, path, frames[label])
                passes[label][kind].append(r)
                print(
                    f"pass {attempt + 1}/{repeats} {label:<6} {kind:<14} {r['frames']:>5} frames {r['wall_s']:6.2f} s "
                    f"wall {r['cpu_s']:6.2f} s cpu {r['peak_rss_mb']:6.0f} MB"
                    + (f"  stages {r['stages_s']} start-up {r['startup_s']:.2f} s" if "stages_s" in r else ""),
                    flush=True,
                )
    return passes


def assemble(
    paths: dict[str, Path],
    frames: dict[str, int],
    lengths: dict[str, float],
    results: dict[str, dict[str, dict[str, Any]]],
    prof: dict[str, Any],
    imports: dict[str, Any],
) -> dict[str, Any]:
    """The JSON's measured body: recordings, best passes, profile, fixed cost, ratios and targets."""
    return {
        "recordings": {
            label: {
                "duration_s": lengths[label],
                "file": path.name,
                "size_mb": round(path.stat().st_size / 1e6, 1),
                "color_frames": frames[label],
            }
            for label, path in paths.items()
        },
        "results": results,
        "profile": prof,
        "fixed_cost": {"armpipe_1s": results["fixed"]["armpipe"], **imports},
        **summarise(results, lengths, prof["cpu_ms_per_frame"]["ingest->gate"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 s and 20 s recordings (a smoke run)")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "armpipe-bench")
    parser.add_argument("--repeats", type=int, default=2, help="passes per measurement, interleaved (default 2)")
    parser.add_argument("--out", type=Path, help="JSON results (default bench/results/command.json)")
    parser.add_argument("--naive-long", action="store_true", help="run the naive script on the long recording too")
    parser.add_argument("--no-busy", action="store_true", help="skip the long recording's one-core-taken passes")
    parser.add_argument("--profile", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--warmup", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.profile:
        print(json.dumps(profile(args.profile, args.warmup)))
        return
    out = args.out or (args.workdir / "command-quick.json" if args.quick else RESULTS)
    all_cases = cases(args.quick)
    started = time.perf_counter()
    paths = bp.ensure_recordings(list(all_cases.values()), args.workdir)
    frames = {label: color_frames(path) for label, path in paths.items()}
    machine_before = bp.machine(bp.parallel_gain())
    passes = run_passes(paths, frames, args.repeats, args.naive_long, busy=not args.no_busy)
    results = {label: {kind: bp.best(runs) for kind, runs in kinds.items()} for label, kinds in passes.items()}
    prof = profile_in_child(paths["short"], warmup=paths["fixed"])
    imports = fixed_cost(paths["fixed"])
    lengths = {label: case.duration_s for label, case in all_cases.items()}
    body = assemble(paths, frames, lengths, results, prof, imports)
    print_report(results, prof, imports, body)
    report = {
        "command": " ".join(["bench/bench_command.py", *sys.argv[1:]]),
        "quick": args.quick,
        "repeats": args.repeats,
        "machine": {"before": machine_before, "after": bp.machine(bp.parallel_gain())},
        **body,
        "elapsed_s": round(time.perf_counter() - started, 1),
    }
    from pipeline.io.atomic import write_json_atomic

    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, report)
    print(f"\nwrote {out} ({report['elapsed_s']:.0f} s)")


def print_report(results: dict, prof: dict, imports: dict, summary: dict) -> None:
    print(f"\n{'recording':<10} {'kind':<14} {'frames':>6} {'wall s':>7} {'cpu s':>7} {'frames/s':>9} {'peak MB':>8}")
    for label, kinds in results.items():
        for kind, r in kinds.items():
            print(
                f"{label:<10} {kind:<14} {r['frames']:>6} {r['wall_s']:>7.2f} {r['cpu_s']:>7.2f} {r['fps']:>9.1f} "
                f"{r['peak_rss_mb']:>8.0f}"
            )
    fixed = results["fixed"]["armpipe"]
    startup = f"start-up {fixed['startup_s']:.2f} s"
    print(f"\nfixed cost, armpipe run on 1 s: {fixed['wall_s']:.2f} s wall = {startup} + {fixed['stages_s']}")
    for name, figures in imports.items():
        packages = ", ".join(f"{k} {v:.2f}" for k, v in list(figures["self_s_by_package"].items())[:8])
        print(f"  {name}: imports {figures['total_s']:.2f} s (self time by package: {packages})")
    print(f"\nCPU per frame, in-process profile of the short recording ({prof['frames']} frames):")
    for part, ms in prof["cpu_ms_per_frame"].items():
        print(f"  {part:<13} {ms:6.2f} ms")
    by_thread = ", ".join(f"{k} {v:.2f}" for k, v in prof.get("ingest_cpu_s_by_thread", {}).items())
    print(f"  by thread (CPU s): {by_thread}")
    functions = ", ".join(f"{k} {v:.2f}" for k, v in list(prof["report_cumulative_s_by_function"].items())[:6])
    print(f"  report: {prof['cpu_s']['report']:.2f} CPU s; a warm rerun under cProfile, by function: {functions}")
    print("\nratios (best passes):")
    for name, value in summary["ratios"].items():
        print(f"  {name:<62} {'-' if value is None else format(value, '6.2f'):>6}")
    print("targets:")
    for t in summary["targets"].values():
        value = "not measured" if t["value"] is None else f"{t['value']:.3f}"
        print(f"  {'met ' if t['met'] else 'MISS'} {t['what']}: {value} (target {t['target']:g})")


if __name__ == "__main__":
    main()
