"""`armpipe run` end to end on simulated sessions: outputs, a batch that survives bad recordings,
untouched inputs, byte-identical reruns, and a run killed with SIGKILL that ends like an uninterrupted one."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.simulate import SimConfig, simulate_session

REPO = Path(__file__).resolve().parents[2]
ARMPIPE = [sys.executable, "-m", "pipeline.cli"]


def _run(args, cwd=REPO, timeout=300):
    return subprocess.run([*ARMPIPE, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _tree_hashes(root: Path) -> dict[str, str]:
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p.relative_to(root.parent)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory) -> Path:
    """Two good sessions (MCAP and a rosbag2 directory) and a folder of bad files beside them."""
    d = tmp_path_factory.mktemp("batch")
    simulate_session(d / "session_a.mcap", SimConfig(duration_s=6.0, seed=21, width=320, height=240))
    simulate_session(d / "session_b", SimConfig(duration_s=5.0, seed=22, width=320, height=240, fmt="rosbag2"))
    return d


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    (d / "empty.mcap").write_bytes(b"")
    (d / "garbage.bag").write_bytes(os.urandom(4096))
    other_topics = d / "other_topics.yaml"
    other_topics.write_text("topics: {color: /usb_cam/image_raw, depth: /usb_cam/depth}\n", encoding="utf-8")
    topicless = d / "topicless.mcap"
    simulate_session(topicless, SimConfig(duration_s=1.0, seed=1, width=160, height=120, params_path=str(other_topics)))
    truncated = d / "truncated.mcap"
    simulate_session(truncated, SimConfig(duration_s=3.0, seed=2, width=160, height=120))
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    return {"empty": d / "empty.mcap", "garbage": d / "garbage.bag", "topicless": topicless, "truncated": truncated}


def _recordings_only(batch_dir: Path) -> list[Path]:
    return [batch_dir / "session_a.mcap", batch_dir / "session_b"]


def test_run_leaves_the_contract_outputs_with_one_row_per_color_frame(batch_dir, tmp_path):
    before = {**_tree_hashes(batch_dir / "session_a.mcap"), **_tree_hashes(batch_dir / "session_b")}
    out = tmp_path / "out"
    res = _run(
        ["run", *_recordings_only(batch_dir), "--params", "params.yaml", "--out", out, "--skip-train", "--no-progress"]
    )
    assert res.returncode == 0, res.stderr
    for rel in (
        "samples.parquet",
        "splits/train.parquet",
        "splits/val.parquet",
        "splits/test.parquet",
        "dwells.parquet",
        "qa/summary.json",
        "qa/report.html",
    ):
        assert (out / rel).is_file(), rel
    samples = pd.read_parquet(out / "samples.parquet")
    truth = pd.concat(
        [pd.read_parquet(batch_dir / "session_a.truth.parquet"), pd.read_parquet(batch_dir / "session_b.truth.parquet")]
    )
    assert len(samples) == len(truth)
    assert sorted(samples["recording"].unique()) == ["session_a", "session_b"]
    summary = json.loads((out / "qa" / "summary.json").read_text())
    for name, rec in summary["recordings"].items():
        rows = samples[samples["recording"] == name]
        assert rec["frames"] == len(rows)
        assert rec["counts"] == rows["status"].value_counts().reindex(rec["counts"].keys(), fill_value=0).to_dict()
    assert summary["totals"]["frames"] == len(samples)
    accepted = samples[samples["status"] == "accepted"]
    assert accepted["split"].notna().all() and samples.loc[samples["status"] != "accepted", "split"].isna().all()
    parts = pd.concat([pd.read_parquet(out / "splits" / f"{s}.parquet") for s in ("train", "val", "test")])
    assert len(parts) == len(accepted)
    # no trajectory on both sides of a split
    assert (parts.groupby(["recording", "trajectory_id"])["split"].nunique() == 1).all()
    # "armpipe run" never modifies its inputs
    after = {**_tree_hashes(batch_dir / "session_a.mcap"), **_tree_hashes(batch_dir / "session_b")}
    assert after == before


def test_a_bad_recording_is_reported_and_skipped_while_the_rest_is_processed(batch_dir, bad_files, tmp_path):
    out = tmp_path / "out"
    res = _run(
        [
            "run",
            batch_dir / "session_a.mcap",
            bad_files["empty"],
            bad_files["garbage"],
            "--out",
            out,
            "--skip-train",
            "--no-progress",
        ]
    )
    assert res.returncode == 3, res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert "empty.mcap" in res.stderr and "garbage.bag" in res.stderr
    summary = json.loads((out / "qa" / "summary.json").read_text())
    assert summary["recordings"]["session_a"]["ok"] is True
    assert summary["recordings"]["empty"]["ok"] is False and summary["recordings"]["empty"]["error"]
    assert summary["totals"]["failed"] == 2
    assert set(pd.read_parquet(out / "samples.parquet")["recording"]) == {"session_a"}


def test_a_recording_without_the_configured_topics_or_truncated_is_named_with_its_reason(bad_files, tmp_path):
    out = tmp_path / "out"
    res = _run(["run", bad_files["topicless"], bad_files["truncated"], "--out", out, "--skip-train", "--no-progress"])
    assert "Traceback" not in res.stderr
    summary = json.loads((out / "qa" / "summary.json").read_text())
    assert summary["recordings"]["topicless"]["ok"] is False
    assert "missing configured topic /camera/color/image_raw" in summary["recordings"]["topicless"]["error"]
    trunc = summary["recordings"]["truncated"]
    assert trunc["ok"] is True and trunc["truncated"] is True
    assert any("truncated" in p for p in trunc["problems"])
    assert 0 < trunc["frames"] < 90
    assert res.returncode == 3


def test_nothing_usable_exits_with_its_own_code_and_one_line(bad_files, tmp_path):
    res = _run(
        ["run", bad_files["empty"], bad_files["garbage"], "--out", tmp_path / "o", "--skip-train", "--no-progress"]
    )
    assert res.returncode == 4
    assert "Traceback" not in res.stderr


@pytest.fixture(scope="module")
def reference_out(batch_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "out"
    res = _run(["run", *_recordings_only(batch_dir), "--out", out, "--skip-train", "--no-progress"])
    assert res.returncode == 0, res.stderr
    return out


def _files(root: Path) -> dict[Path, bytes]:
    return {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_two_fresh_runs_give_byte_identical_outputs(batch_dir, reference_out, tmp_path):
    out = tmp_path / "again"
    res = _run(["run", *_recordings_only(batch_dir), "--out", out, "--skip-train", "--no-progress"])
    assert res.returncode == 0, res.stderr
    assert _files(out) == _files(reference_out)


def _staged(out: Path, name: str) -> bool:
    """Whether the run's staging folder (where every output is written before it is moved into place) has it."""
    return any((d / name).exists() for d in out.glob(".armpipe-staging-*"))


# Where a kill lands is chosen by what the run has left on disk, not by a delay (a delay lands anywhere, or after
# the end, on a loaded machine): "reading" as soon as the output folder exists (the recordings are being read, no
# output yet), "dataset" as soon as samples.parquet is staged (the split files are being written), "report" as
# soon as qa/summary.json is staged (the report, the last file, is being made). Outputs are staged in
# --out/.armpipe-staging-HOST-PID/ and moved into place only when all are complete. The three kills hit three
# runs in a row on one folder, each restarted over what the one before left, then one run finishes it.
KILL_WHEN = {
    "reading": lambda out: out.is_dir(),
    "dataset": lambda out: _staged(out, "samples.parquet"),
    "report": lambda out: _staged(out, "qa/summary.json"),
}


def _final_outputs(out: Path) -> list[str]:
    """Outputs under their final names (armpipe's temporaries, lock and staging folder start with a dot)."""
    return sorted(
        str(p.relative_to(out))
        for p in out.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(out).parts)
    )


def _run_and_kill(batch_dir: Path, out: Path, kill_when: str) -> list[str]:
    """Start a run into ``out``, SIGKILL it at ``kill_when``; prove it was cut there; return what it left."""
    proc = subprocess.Popen(
        [*ARMPIPE, "run", *map(str, _recordings_only(batch_dir)), "--out", str(out), "--skip-train", "--no-progress"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    reached = KILL_WHEN[kill_when]
    deadline = time.monotonic() + 280
    while not reached(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    running = proc.poll() is None
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert running and reached(out), f"the run ended (exit {proc.returncode}) before the {kill_when} point"
    assert proc.returncode == -signal.SIGKILL  # the kill, not the run's own end, stopped it
    left = _final_outputs(out)
    assert "qa/report.html" not in left, (kill_when, left)  # the last output: the run had not finished
    for name in left:  # never half a file under a final name
        if name.endswith(".parquet"):
            pd.read_parquet(out / name)
        elif name.endswith(".json"):
            json.loads((out / name).read_text())
    return left


def test_runs_killed_with_sigkill_mid_run_and_restarted_end_with_the_outputs_of_an_uninterrupted_run(
    batch_dir, reference_out, tmp_path
):
    out = tmp_path / "killed"
    for point in ("reading", "dataset", "report"):
        left = _run_and_kill(batch_dir, out, point)
        assert left == [], (point, left)  # nothing is moved into place before every output is complete
        if point == "dataset":  # the run had really written its dataset when it was killed
            staged = max(out.glob(".armpipe-staging-*"), key=lambda d: d.stat().st_mtime)
            assert len(pd.read_parquet(staged / "samples.parquet")) == len(
                pd.read_parquet(reference_out / "samples.parquet")
            )
    res = _run(["run", *_recordings_only(batch_dir), "--out", out, "--skip-train", "--no-progress"])
    assert res.returncode == 0, res.stderr
    assert _files(out) == _files(reference_out)  # byte for byte, and no temporary or lock left behind


def test_two_recordings_with_one_stem_are_refused_before_any_work(batch_dir, tmp_path):
    twin = tmp_path / "other"
    twin.mkdir()
    shutil.copy2(batch_dir / "session_a.mcap", twin / "session_a.mcap")  # a different file, the same stem
    res = _run(["run", batch_dir / "session_a.mcap", twin, "--out", tmp_path / "out", "--skip-train"])
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "share the name 'session_a'" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_run_that_cannot_write_its_outputs_leaves_the_previous_ones_and_says_so(batch_dir, reference_out, tmp_path):
    """Disk full while the report is written: one line, exit 1, the earlier run's outputs byte-identical."""
    import errno
    import shutil

    out = tmp_path / "full"
    shutil.copytree(reference_out, out)
    before = _files(out)
    script = (
        "import errno, sys\n"
        "import pipeline.report as report\n"
        "def full(*a, **k):\n"
        "    raise OSError(errno.ENOSPC, 'No space left on device', str(a[0]))\n"
        "report.write_report = full\n"
        "from pipeline.cli import main\n"
        "main(sys.argv[1:])\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", script, "run", *map(str, _recordings_only(batch_dir)), "--out", str(out),
         "--skip-train", "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 1, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "could not write the outputs (No space left on device)" in lines[0], res.stderr
    assert errno.ENOSPC and _files(out) == before


def test_a_batch_is_planned_longest_first_and_a_short_last_wave_gets_the_free_cores(tmp_path):
    from pipeline.run.workers import batch_plan

    sizes = {"a.mcap": 300, "b.mcap": 100, "c.mcap": 500, "d.mcap": 100, "e.mcap": 200}
    paths = []
    for name, size in sizes.items():
        (tmp_path / name).write_bytes(b"x" * size)
        paths.append(tmp_path / name)
    bag2 = tmp_path / "f"  # a rosbag2 directory counts its files
    bag2.mkdir()
    (bag2 / "metadata.yaml").write_bytes(b"x" * 350)
    (bag2 / "f_0.db3").write_bytes(b"x" * 50)
    paths.append(bag2)
    plan = batch_plan(paths, workers=4)
    assert [paths[i].name for i, _ in plan] == ["c.mcap", "f", "a.mcap", "e.mcap", "b.mcap", "d.mcap"]  # ties: given
    assert [t for _, t in plan] == [1, 1, 1, 1, 2, 2]  # 6 on 4 workers: the last 2 share the 4 cores
    assert [t for _, t in batch_plan(paths[:4], workers=4)] == [1, 1, 1, 1]
    assert [t for _, t in batch_plan(paths[:5], workers=2)] == [1, 1, 1, 1, 2]
    assert sorted(i for i, _ in batch_plan(paths, workers=1)) == list(range(len(paths)))


def test_batch_workers_start_without_the_command_line_and_outputs_do_not_depend_on_the_order(
    batch_dir, reference_out, tmp_path
):
    """Each spawned worker imports the pipeline, not typer and the CLI (multiprocessing would run the parent's
    main module in it); the recordings given in the other order leave the same bytes."""
    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1", "ARMPIPE_WORKERS": "2"}  # a small batch: workers forced
    out = tmp_path / "out"
    res = subprocess.run(
        [*ARMPIPE, "run", *map(str, reversed(_recordings_only(batch_dir))), "--out", str(out), "--skip-train",
         "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    imports = re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", res.stderr, re.M)
    assert imports.count("pipeline.run.recording") == 3  # the parent and its two workers
    assert imports.count("pipeline.run.chain") == 1  # workers run one recording each, never the batch's chain
    assert imports.count("typer") == 1  # the parent only
    assert _files(out) == _files(reference_out)


def test_a_small_batch_runs_in_the_commands_own_process_with_the_same_outputs(batch_dir, reference_out, tmp_path):
    """Workers cost a start-up each (imports): a batch far smaller than SPAWN_MIN_BATCH_BYTES runs in the
    command's process; the forced-worker run above leaves the same bytes."""
    env = {k: v for k, v in os.environ.items() if k != "ARMPIPE_WORKERS"} | {"PYTHONPROFILEIMPORTTIME": "1"}
    out = tmp_path / "out"
    res = subprocess.run(
        [*ARMPIPE, "run", *map(str, _recordings_only(batch_dir)), "--out", str(out), "--skip-train", "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    imports = re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", res.stderr, re.M)
    assert imports.count("pipeline.run.chain") == 1
    assert _files(out) == _files(reference_out)


def test_a_workers_setting_that_is_not_a_number_is_refused_in_one_line(batch_dir, tmp_path):
    res = subprocess.run(
        [*ARMPIPE, "run", *map(str, _recordings_only(batch_dir)), "--out", str(tmp_path / "out"), "--skip-train",
         "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300, env={**os.environ, "ARMPIPE_WORKERS": "two"},
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "ARMPIPE_WORKERS='two'" in lines[0], res.stderr


def test_too_few_train_rows_publish_the_dataset_without_models_and_say_so(
    small_session, repo_params, tmp_path, monkeypatch
):
    """As with no train rows at all: the dataset, splits and QA are published, the problems say why there are no
    models. Before, the whole run failed (exit 2, nothing published) naming the vanished staging folder's
    splits/train.parquet."""
    import pipeline.learning.train as train
    from pipeline.learning.inputs import TooFewTrainingRows
    from pipeline.run.chain import run_batch

    def too_few(splits, params, out):  # what train_models says of a session with 3 accepted train rows
        raise TooFewTrainingRows("3 accepted rows in the train split; training needs at least 10", path=splits)

    monkeypatch.setattr(train, "train_models", too_few)
    out = tmp_path / "out"
    outcome = run_batch([small_session], repo_params, out, skip_train=False)
    assert outcome.exit_code == 0
    assert (out / "samples.parquet").is_file() and (out / "qa" / "report.html").is_file()
    assert not (out / "models").exists() and not (out / "metrics.json").exists()
    assert (
        "3 accepted rows in the train split; training needs at least 10: models not trained" in outcome.summary.problems
    )
    assert not [p for p in out.iterdir() if p.name.startswith(".armpipe-staging")]
