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
COPIED = ["pipeline", "schemas", "robots", "params.yaml", "dvc.yaml", "pyproject.toml"]
STAGES = ["ingest", "sync", "locate", "gate", "split", "train", "evaluate", "report"]
DOWNSTREAM = {name: STAGES[i:] for i, name in enumerate(STAGES)}


def _env(cwd: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    # the copy's own pipeline/, ahead of whatever checkout an editable install of armpipe points at
    env["PYTHONPATH"] = str(cwd)
    return env


def _sh(args: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(args, cwd=cwd, env=_env(cwd), capture_output=True, text=True, timeout=900)
    if check and res.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return res


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory) -> Path:
    """A short session like the bundled sample (JPEG color, depth only on the gripper), to keep this test quick."""
    from pipeline.simulate import SimConfig, simulate_session

    out = tmp_path_factory.mktemp("rec") / "lab_session_short.mcap"
    simulate_session(
        out,
        SimConfig(duration_s=5.0, seed=0, width=320, height=240, color_encoding="jpeg", depth_background="backdrop"),
    )
    return out


def _fresh_copy(dest: Path, recording: Path) -> Path:
    dest.mkdir()
    (dest / "recordings").mkdir()
    shutil.copy2(recording, dest / "recordings" / recording.name)
    for name in COPIED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, dest / name)
    params = yaml.safe_load((dest / "params.yaml").read_text())
    params["train"].update(  # keep the test quick: small nets, few epochs
        {"epochs": 8, "ik_epochs": 8, "synth_samples": 1500, "hidden": [64, 64], "ik_hidden": [64, 64]}
    )
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _sh(["git", "init", "-q"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "copy"], dest)
    _sh(["dvc", "init", "-q"], dest)
    _sh(["dvc", "config", "core.analytics", "false"], dest)
    return dest


def _ran(output: str) -> set[str]:
    return {s for s in STAGES if f"Running stage '{s}'" in output}


@pytest.mark.slow
def test_dvc_repro_rebuilds_exactly_what_changed(tmp_path, small_recording):
    work = _fresh_copy(tmp_path / "a", small_recording)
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
    first_splits = {s: (work / f"data/splits/{s}.parquet").read_bytes() for s in ("train", "val", "test")}
    first_metrics = json.loads((work / "data/eval/metrics.json").read_text())

    second = _sh(["dvc", "repro"], work)
    assert _ran(second.stdout) == set(), second.stdout
    status = _sh(["dvc", "status"], work)
    assert "up to date" in status.stdout, status.stdout

    # `armpipe run` on the same recording and params gives byte-identical samples and splits
    _sh(["armpipe", "run", "recordings", "--params", "params.yaml", "--out", "runout", "--skip-train"], work)
    assert (work / "runout/samples.parquet").read_bytes() == (work / "data/samples.parquet").read_bytes()
    for split, data in first_splits.items():
        assert (work / f"runout/splits/{split}.parquet").read_bytes() == data, split
    # ... and the same qa/summary.json, but for the metrics it did not train for: the report stage reads the gate
    # stage's summary entries (data/gate_summary.json) instead of gating again
    ran, repro = (json.loads((work / d / "qa/summary.json").read_text()) for d in ("runout", "."))
    assert repro.pop("metrics") is not None and ran.pop("metrics") is None
    assert ran == repro

    # editing a stage's module makes DVC name that stage (and only stages after it)
    for stage, module in (("locate", "pipeline/stages/locate.py"), ("split", "pipeline/stages/split.py")):
        path = work / module
        original = path.read_text()
        path.write_text(original + "\n# touched\n")
        named = {s for s in STAGES if f"{s}:" in _sh(["dvc", "status"], work).stdout}
        path.write_text(original)
        # the stage itself, maybe later stages that import its code, never an earlier one (later ones whose
        # inputs are the stage's outputs are named once it has re-run)
        assert stage in named and named <= set(DOWNSTREAM[stage]), (stage, named)

    params = yaml.safe_load((work / "params.yaml").read_text())
    params["gate"]["allow_rmse"] = 0.02
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    third = _sh(["dvc", "repro"], work)
    assert _ran(third.stdout) == set(DOWNSTREAM["gate"]), third.stdout

    # a second fresh copy gives byte-identical splits and equal metrics
    other = _fresh_copy(tmp_path / "b", small_recording)
    _sh(["dvc", "repro"], other)
    for split, data in first_splits.items():
        assert (other / f"data/splits/{split}.parquet").read_bytes() == data, split
    assert json.loads((other / "data/eval/metrics.json").read_text()) == first_metrics


def test_dvc_yaml_lists_every_module_each_stage_imports():
    """Each stage's deps in dvc.yaml cover the import closure of its entry point (tests/dvc_deps.py)."""
    from dvc_deps import ENTRY_POINTS, stage_code_deps

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for name in stages:
        assert name in ENTRY_POINTS, f"dvc.yaml stage {name} has no entry point in tests/dvc_deps.py"
        deps = stages[name]["deps"]
        missing = [
            f for f in stage_code_deps(name) if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps)
        ]
        assert not missing, f"dvc.yaml stage {name} lacks deps {missing}"
        assert "schemas" in deps and "robots" in deps, name
