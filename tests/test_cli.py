"""The command line: subcommands that tests elsewhere do not drive, and one-line failures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

from pipeline.schema import to_table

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
