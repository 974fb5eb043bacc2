"""The command line: subcommands that tests elsewhere do not drive, and one-line failures."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from pipeline.io.tables import to_table

REPO = Path(__file__).resolve().parents[1]


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_synth_dataset_writes_split_files_in_the_samples_schema(tmp_path):
    res = _run("synth-dataset", tmp_path, "--n-train", 60, "--n-val", 10, "--n-test", 12, "--seed", 3)
    assert res.returncode == 0, res.stderr
    sizes = {s: len(pd.read_parquet(tmp_path / f"{s}.parquet")) for s in ("train", "val", "test")}
    assert sizes == {"train": 60, "val": 10, "test": 12}
    train = pd.read_parquet(tmp_path / "train.parquet")
    to_table(train, "samples")
    assert (train["status"] == "accepted").all() and (train["split"] == "train").all()


def test_a_missing_params_file_is_one_line_and_exit_2(tmp_path):
    res = _run("run", "recordings", "--params", tmp_path / "nope.yaml", "--out", tmp_path / "o", "--skip-train")
    assert res.returncode == 2
    assert (
        res.stderr.strip()
        == f"armpipe: error: {tmp_path / 'nope.yaml'}: cannot read params file (No such file or directory)"
    )


def test_inspect_of_something_that_is_not_a_recording_is_one_line(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("hello", encoding="utf-8")
    res = _run("inspect", bad)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "notes.txt" in res.stderr and "Traceback" not in res.stderr


def test_inspect_json_of_the_sample_recording_lists_its_topics():
    import json

    res = _run("inspect", "recordings/lab_session_demo.mcap", "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    counts = {t["name"]: t["count"] for t in report["topics"]}
    assert counts["/camera/color/image_raw"] == 450


# --- the console script itself: usage errors, --version, -v / -q --------------------------------------------

ARMPIPE = Path(sys.executable).parent / "armpipe"  # the installed console script, not `python -m`


def _armpipe(*args, cwd: Path = REPO, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(ARMPIPE), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["inpsect", "x.mcap"], "Error: No such command 'inpsect'. Did you mean 'inspect'"),
        (["run"], "Error: Missing argument 'RECORDING...'."),
        (["inspect"], "Error: Missing argument 'recording'."),
        (["run", "recordings", "--out", "o", "--bogus"], "Error: No such option: --bogus"),
        (["simulate", "x.mcap", "--duration", "abc"], "Error: Invalid value for '--duration'"),
        (["--verbose", "--quiet", "inspect", "x.mcap"], "Error: Invalid value for '--verbose' / '--quiet'"),
        (["run", "recordings"], "Error: Missing option '--out'."),
    ],
    ids=["unknown-command", "missing-argument", "missing-recording", "unknown-option", "bad-value", "v-and-q", "out"],
)
def test_usage_errors_exit_2_with_clicks_own_message(tmp_path, args, message):
    res = _armpipe(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and errors[0].startswith(message), res.stderr
    assert res.stderr.splitlines()[0].startswith("Usage: armpipe"), res.stderr
    assert "internal error" not in res.stderr and "Traceback" not in res.stderr
    assert res.stdout == "" and not list(tmp_path.iterdir())  # nothing ran


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "/proc/armpipe/x.mcap", "--duration", 1],
        ["export", "lerobot", REPO / "recordings", "/proc/armpipe"],
    ],
    ids=["simulate", "export-lerobot"],
)
def test_an_output_path_nothing_can_be_created_in_is_one_line_not_an_internal_error(tmp_path, args):
    res = _armpipe(*args, cwd=tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.returncode in (1, 2) and len(lines) == 1, res.stderr
    assert lines[0].startswith(f"armpipe: error: {args[-1] if args[0] == 'export' else args[1]}: "), res.stderr
    assert "internal error" not in res.stderr


def test_simulate_never_replaces_a_recording_it_did_not_write(tmp_path):
    """A mistyped OUT naming a lab's recording is refused (exit 2, the file untouched); a session simulated
    there before (its truth beside it) is simulated again."""
    real = tmp_path / "lab.mcap"
    shutil.copy2(REPO / "recordings" / "lab_session_demo.mcap", real)
    before = real.read_bytes()
    res = _armpipe("simulate", real, "--duration", 1, "--width", 160, "--height", 120, cwd=tmp_path)
    assert res.returncode == 2 and real.read_bytes() == before, res.stderr
    assert res.stderr.strip() == (
        f"armpipe: error: {real}: exists and is not a simulated session (no lab.truth.parquet beside it): "
        "armpipe simulate never replaces a recording; choose another path"
    )
    sim = tmp_path / "sim.mcap"
    for _ in range(2):
        res = _armpipe("-q", "simulate", sim, "--duration", 1, "--width", 160, "--height", 120, cwd=tmp_path)
        assert res.returncode == 0 and (tmp_path / "sim.truth.parquet").is_file(), res.stderr


@pytest.mark.parametrize(
    ("cache", "reason"),
    [
        ("recs/a.mcap", "--cache exists and is not a directory"),
        ("recs/cache", "--cache is inside the input"),
        ("/proc/armpipe_cache", "--cache is not writable"),
    ],
    ids=["a-recording", "inside-the-input", "not-writable"],
)
def test_a_cache_folder_that_cannot_be_used_is_one_line_and_exit_2_before_any_work(tmp_path, cache, reason):
    """--cache is checked as --out is; it was written inside the recordings folder, or failed per recording
    ('skipped ...: cache: [Errno 20] Not a directory') and then as an output error (exit 1)."""
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "a.mcap").write_bytes(b"not read: refused before")
    res = _armpipe("run", "recs", "--out", "out", "--cache", cache, "--skip-train", cwd=tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert lines[0].startswith(f"armpipe: error: {cache}: {reason}"), res.stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.mcap", "recs"]  # nothing written anywhere


def test_version_prints_the_package_version():
    from importlib.metadata import version

    import pipeline

    res = _armpipe("--version")
    assert res.returncode == 0, res.stderr
    assert res.stdout == f"armpipe {pipeline.__version__}\n" and res.stderr == ""
    assert version("armpipe") == pipeline.__version__  # pyproject's version and the package's agree


def test_verbose_logs_training_epochs_and_the_commands_time(tmp_path):
    params = tmp_path / "params.yaml"
    robot = REPO / "robots" / "hex7bot_left.yaml"
    params.write_text(
        f"robot: {robot}\n"
        "train: {epochs: 2, ik_epochs: 2, hidden: [16, 16], ik_hidden: [16, 16], synth_samples: 200, patience: 5}\n",
        encoding="utf-8",
    )
    made = _armpipe("synth-dataset", tmp_path / "splits", "--n-train", 200, "--n-val", 40, "--n-test", 40,
                    "--params", params)  # fmt: skip
    assert made.returncode == 0, made.stderr
    res = _armpipe("-v", "train", "--splits", tmp_path / "splits", "--out", tmp_path / "models", "--params", params)
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    epoch = r"armpipe INFO pipeline\.learning\.train: epoch 1/2: .*"
    assert [ln for ln in lines if re.fullmatch(epoch, ln)], res.stderr
    assert [ln for ln in lines if re.fullmatch(r"armpipe DEBUG pipeline\.cli: armpipe train took \d+\.\d\d s", ln)]
    # one format: every record starts "armpipe LEVEL logger:" (a captured warning's source line is indented)
    records = [ln for ln in lines if ln and not ln[0].isspace()]
    assert all(re.match(r"armpipe (DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ", ln) for ln in records), res.stderr
    assert (tmp_path / "models" / "fk.onnx").is_file()


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("short")
    res = _armpipe("-q", "simulate", folder / "short.mcap", "--duration", 3, cwd=folder)
    assert res.returncode == 0 and res.stdout == "" and res.stderr == "", res.stderr
    return folder / "short.mcap"


def test_quiet_run_prints_nothing_and_still_writes_every_output(short_recording, tmp_path):
    out = tmp_path / "out"
    res = _armpipe("-q", "run", short_recording, "--params", REPO / "params.yaml", "--out", out, "--skip-train")
    assert res.returncode == 0, res.stderr
    assert res.stdout == "" and res.stderr == ""  # no progress bars, no table, no log
    for name in ("samples.parquet", "splits/train.parquet", "qa/summary.json", "qa/report.html"):
        assert (out / name).is_file(), name


def test_a_batch_with_a_device_a_fifo_and_a_dangling_link_names_each_and_uses_the_rest(short_recording, tmp_path):
    """`run /dev/zero FOLDER`: the device, and the folder's FIFO and dangling link named .mcap, each fail with one
    line (exit 3); the good recording is processed. Before, the cache's hashing read /dev/zero (or blocked on
    the FIFO) forever, and the dangling link was silently left out."""
    import os

    folder = tmp_path / "recs"
    folder.mkdir()
    os.symlink(short_recording, folder / "short.mcap")
    gone = tmp_path / "unmounted" / "gone.mcap"
    os.symlink(gone, folder / "gone.mcap")
    os.mkfifo(folder / "pipe.mcap")
    out = tmp_path / "out"
    res = _armpipe(
        "-q", "run", "/dev/zero", folder, "--params", REPO / "params.yaml", "--out", out, "--skip-train", timeout=120
    )
    assert res.returncode == 3, res.stderr
    assert sorted(res.stderr.splitlines()) == sorted(
        [
            f"armpipe: skipped {folder / 'gone.mcap'}: not found (a symbolic link to {gone}, which does not exist)",
            f"armpipe: skipped {folder / 'pipe.mcap'}: not a regular file",
            "armpipe: skipped /dev/zero: not a regular file",
        ]
    )
    samples = pd.read_parquet(out / "samples.parquet")
    assert set(samples["recording"]) == {"short"} and len(samples) > 0


def test_verbose_run_logs_each_stages_time(short_recording, tmp_path):
    out = tmp_path / "out"
    res = _armpipe(
        "-v", "run", short_recording, "--params", REPO / "params.yaml", "--out", out, "--skip-train", "--no-progress"
    )
    assert res.returncode == 0, res.stderr
    debug = [ln for ln in res.stderr.splitlines() if ln.startswith("armpipe DEBUG ")]
    timed = [ln for ln in debug if re.search(r"\d+\.\d\d s$", ln)]
    for stage in ("split", "report"):
        assert [ln for ln in timed if f" {stage}" in ln], res.stderr
    assert "armpipe run took" in timed[-1]
    assert "armpipe run" in res.stdout  # the summary table is still shown


def _hostile_mcap(path: Path, topic: str) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.start()
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channel = writer.register_channel(topic, "cdr", schema)
        for i in range(3):
            data = b"\x00\x01\x00\x00" + (2).to_bytes(4, "little") + b"x\x00"
            writer.add_message(channel, log_time=i * 10**8, data=data, publish_time=i * 10**8)
        writer.finish()


def test_inspect_prints_recording_strings_inert(tmp_path):
    topic = "/cam\x1b[2J\x1b]0;pwned\x07[/]\u202eevil\nno problems found"  # a fake line of its own, too
    rec = tmp_path / "hostile.mcap"
    _hostile_mcap(rec, topic)
    res = _armpipe("inspect", rec, "--params", REPO / "params.yaml")
    assert res.returncode == 0, res.stderr
    assert "\x1b" not in res.stdout and "\x07" not in res.stdout and "\u202e" not in res.stdout
    assert "/cam\\x1b[2J\\x1b]0;pwned\\x07[/]\\u202eevil\\x0ano problems found" in res.stdout  # readable, one row
    from pipeline.commands.inspect import inspect_recording

    report = inspect_recording(rec)
    text = json.dumps(report, indent=2, sort_keys=True)  # what --json prints
    assert "\x1b" not in text and topic in [t["name"] for t in json.loads(text)["topics"]]  # exact name kept


# What `armpipe run` of one recording must not import: the training stack (torch, onnx), the cluster client,
# exporters, the readers of other formats and rosbags' built-in type stores (the recording embeds its message
# definitions), pandas (with dateutil and pyarrow.compute: the stages hand numpy columns, pipeline.io.frame).
# Each of these cost 0.1-1.5 s of every run's start-up. The calibration solver (scipy.optimize,
# scipy.spatial, pipeline.calibration.fit: 0.76-0.94 s cumulative on the shared machine) is on the default
# path since the calibrated references are the default (issue 23); a run with them pinned nominal must not.
NOT_ON_THE_RUN_PATH = (
    "torch", "onnx", "onnxruntime", "dask", "distributed", "lerobot",
    "foxglove", "pipeline.learning.train", "pipeline.exporters", "rosbags.rosbag1",
    "rosbags.rosbag2", "apsw", "rosbags.typesys.stores.ros2_humble", "rosbags.typesys.stores.ros1_noetic",
    "pandas", "dateutil", "pyarrow.compute",
)  # fmt: skip
SOLVER = ("scipy.optimize", "scipy.spatial", "pipeline.calibration.fit")
PINNED_NOMINAL = "camera: {source: tf_static}\nsync: {camera_time_offset_s: 0.0}\ngate: {model: nominal}\n"


@pytest.mark.parametrize("pinned", [False, True], ids=["default", "pinned-nominal"])
def test_run_imports_only_what_it_uses(short_recording, tmp_path, pinned):
    import os

    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1"}
    out = tmp_path / "out"
    params = REPO / "params.yaml"
    if pinned:
        params = tmp_path / "pinned.yaml"
        params.write_text(f"robot: {REPO / 'robots' / 'hex7bot_left.yaml'}\n" + PINNED_NOMINAL)
    res = subprocess.run(
        [str(Path(sys.executable).parent / "armpipe"), "-q", "run", str(short_recording), "--params",
         str(params), "--out", str(out), "--skip-train"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    imported = {m.group(1) for m in re.finditer(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", res.stderr, re.M)}
    assert {"pyarrow.parquet", "pipeline.stages.ingest", "pipeline.readers._mcap"} <= imported  # the parse sees them
    banned = NOT_ON_THE_RUN_PATH + (SOLVER if pinned else ())
    unwanted = sorted(m for m in imported if any(m == p or m.startswith(p + ".") for p in banned))
    assert unwanted == [], unwanted
    assert (out / "qa" / "report.html").is_file()


def test_the_command_ends_without_the_interpreters_teardown_but_with_all_a_normal_exit_does(tmp_path):
    """Threads joined, atexit handlers run, buffered output flushed, the exit code kept; only the freeing of
    every object (an object's ``__del__`` at teardown) is skipped. From other code, main raises SystemExit."""
    script = (
        "import atexit, sys, threading, time\n"
        "from pathlib import Path\n"
        f"out = Path({str(tmp_path)!r})\n"
        "atexit.register(lambda: (out / 'atexit').write_text('ran'))\n"
        "threading.Thread(target=lambda: (time.sleep(0.3), (out / 'thread').write_text('joined'))).start()\n"
        "class Freed:\n"
        "    def __del__(self):\n"
        "        (out / 'teardown').write_text('freed')\n"
        "kept = Freed()\n"
        "sys.stdout.write('x' * 100000)\n"
        "from pipeline.cli import main\n"
        "main(sys.argv[1:])\n"
        "(out / 'after').write_text('not reached')\n"
    )
    res = subprocess.run([sys.executable, "-c", script, "--version"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout == "x" * 100000 + "armpipe 0.1.0\n", res.stderr
    assert (tmp_path / "thread").is_file() and (tmp_path / "atexit").is_file()
    assert not (tmp_path / "after").exists() and not (tmp_path / "teardown").exists()
    res = subprocess.run([sys.executable, "-c", script, "inspect", tmp_path / "none.mcap"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert res.returncode == 2 and "armpipe: error:" in res.stderr
    (tmp_path / "caller.py").write_text("from pipeline.cli import main\ndef run():\n    main(['--version'])\n")
    called = "import caller\ntry:\n    caller.run()\nexcept SystemExit as e:\n    print('raised', e.code)\n"
    res = subprocess.run([sys.executable, "-c", called], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.stdout.endswith("raised 0\n"), res.stdout


def test_the_readmes_main_command_trains_evaluates_and_reports(tmp_path):
    """`armpipe run recordings/ --params P --out DIR` as the README's first line runs it (training included, with
    2 epochs here), as a process: models, metrics and report written, and the -v log times every stage."""
    import yaml

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["train"].update(epochs=2, ik_epochs=2)
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(params))
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "-v", "run", "recordings", "--params", params_file, "--out", out],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("samples.parquet", "metrics.json", "qa/report.html", "models/fk.onnx", "models/ik.onnx"):
        assert (out / name).is_file(), name
    stages = dict(re.findall(r"pipeline\.run\.chain: (split|train|evaluate|report): ([0-9.]+) s", proc.stderr))
    assert set(stages) == {"split", "train", "evaluate", "report"}, proc.stderr[-3000:]
    assert float(stages["split"]) < 2.0  # the split of 450 frames
    assert set(json.loads((out / "metrics.json").read_text())) >= {"fk", "ik"}


def test_python_dash_m_pipeline_is_the_armpipe_command():
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "pipeline", "--version"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.startswith("armpipe "), res.stderr
