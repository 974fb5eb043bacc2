"""The DVC pipeline in a temporary git repo of a fresh copy: repro, no-op repro, a gate change re-runs only
what follows the gate, and two fresh runs give byte-identical splits and equal metrics."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
COPIED = ["pipeline", "schemas", "robots", "recordings", "params.yaml", "dvc.yaml", "pyproject.toml"]
STAGES = ["ingest", "sync", "detect", "gate", "split", "train", "evaluate", "report"]

pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    env["PYTHONPATH"] = ""  # the copy's own pipeline/ is imported from its working directory
    return env


def _sh(args: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=900)
    if check and res.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return res


def _fresh_copy(dest: Path) -> Path:
    dest.mkdir()
    for name in COPIED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, dest / name)
    params = yaml.safe_load((dest / "params.yaml").read_text())
    params["train"].update({"epochs": 15, "synth_samples": 2000, "patience": 5})  # keep the test quick
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _sh(["git", "init", "-q"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "copy"], dest)
    _sh(["dvc", "init", "-q"], dest)
    _sh(["dvc", "config", "core.analytics", "false"], dest)
    return dest


def _ran(output: str) -> set[str]:
    return {s for s in STAGES if f"Running stage '{s}'" in output}


def test_dvc_repro_rebuilds_exactly_what_changed(tmp_path):
    work = _fresh_copy(tmp_path / "a")
    first = _sh(["dvc", "repro"], work)
    assert _ran(first.stdout) == set(STAGES), first.stdout
    for out in (
        "data/samples.parquet",
        "data/splits/train.parquet",
        "models/fk.onnx",
        "models/ik.onnx",
        "data/eval/metrics.json",
        "qa/report.html",
        "qa/summary.json",
    ):
        assert (work / out).is_file(), out

    second = _sh(["dvc", "repro"], work)
    assert _ran(second.stdout) == set(), second.stdout
    status = _sh(["dvc", "status"], work)
    assert "up to date" in status.stdout, status.stdout

    params = yaml.safe_load((work / "params.yaml").read_text())
    params["gate"]["allow_rmse"] = 0.02
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    third = _sh(["dvc", "repro"], work)
    assert _ran(third.stdout) == {"gate", "split", "train", "evaluate", "report"}, third.stdout

    # back to the shipped gate: the outputs must equal those of a second, fresh copy
    params["gate"]["allow_rmse"] = 0.025
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _sh(["dvc", "repro"], work)
    other = _fresh_copy(tmp_path / "b")
    _sh(["dvc", "repro"], other)
    for split in ("train", "val", "test"):
        assert (work / f"data/splits/{split}.parquet").read_bytes() == (
            other / f"data/splits/{split}.parquet"
        ).read_bytes()
    m1 = json.loads((work / "data/eval/metrics.json").read_text())
    m2 = json.loads((other / "data/eval/metrics.json").read_text())
    assert m1 == m2
