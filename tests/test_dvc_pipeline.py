"""The DVC pipeline in a temporary git repo of a fresh copy: repro, no-op repro, a gate change re-runs only
what follows the gate, and two fresh runs give byte-identical splits and equal metrics; a growing archive
(one stage instance per recording, archive.yaml from `armpipe dvc-stages`) runs only what a new recording
needs, and `dvc status` names exactly that."""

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
STAGES = ["ingest", "sync", "locate", "calibrate", "gate", "split", "train", "evaluate", "report"]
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


def _fresh_copy(dest: Path, recording: Path | list[Path]) -> Path:
    dest.mkdir()
    (dest / "recordings").mkdir()
    for rec in recording if isinstance(recording, list) else [recording]:
        shutil.copy2(rec, dest / "recordings" / rec.name)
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
    _sh(["armpipe", "dvc-stages"], dest)  # archive.yaml: this copy's recordings
    _sh(["git", "init", "-q"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], dest)
    _sh(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "copy"], dest)
    _sh(["dvc", "init", "-q"], dest)
    _sh(["dvc", "config", "core.analytics", "false"], dest)
    return dest


def _ran(output: str) -> set[str]:
    """The stages that ran, by name (a per-recording instance ``ingest@lab`` counts as ``ingest``)."""
    return {s for s in STAGES if f"Running stage '{s}'" in output or f"Running stage '{s}@" in output}


def _instances(output: str) -> set[str]:
    """Every stage instance that ran: ``ingest@lab_a``, ``gate``, ..."""
    return {line.split("'")[1] for line in output.splitlines() if line.startswith("Running stage '")}


def _named(status: str) -> set[str]:
    """The stage instances ``dvc status`` names (its unindented ``name:`` lines)."""
    return {line[:-1] for line in status.splitlines() if line.endswith(":") and not line[0].isspace()}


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
    assert (work / "runout/dwells.parquet").read_bytes() == (work / "data/dwells.parquet").read_bytes()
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
        named = {n.split("@")[0] for n in _named(_sh(["dvc", "status"], work).stdout)}
        path.write_text(original)
        # the stage itself, maybe later stages that import its code, never an earlier one (later ones whose
        # inputs are the stage's outputs are named once it has re-run)
        assert stage in named and named <= set(DOWNSTREAM[stage]), (stage, named)

    params = yaml.safe_load((work / "params.yaml").read_text())
    # a gate that changes the gated samples (against a calibrated arm a number is a ceiling on the automatic gate,
    # so one above it changes nothing and DVC rightly stops at the gate; 0.5 mm is below any automatic gate)
    params["gate"]["allow_rmse"] = 0.0005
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
        deps = stages[name].get("do", stages[name])["deps"]  # a per-recording (foreach) stage's under `do`
        missing = [
            f for f in stage_code_deps(name) if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps)
        ]
        assert not missing, f"dvc.yaml stage {name} lacks deps {missing}"
        assert "schemas" in deps and "robots" in deps, name


def _sim(path: Path, seed: int) -> Path:
    from pipeline.simulate import SimConfig, simulate_session

    simulate_session(path, SimConfig(duration_s=2.0, seed=seed, width=320, height=240, color_encoding="jpeg",
                                     depth_background="backdrop"))  # fmt: skip
    path.with_name(path.stem + ".truth.parquet").unlink()
    return path


def test_the_per_recording_stages_are_one_instance_per_recording_of_archive_yaml():
    """dvc.yaml's ingest, sync and locate are foreach stages over archive.yaml, which lists recordings/."""
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    assert "archive.yaml" in dvc["vars"]
    for name in ("ingest", "sync", "locate"):
        assert dvc["stages"][name]["foreach"] == "${archive}", name
        assert dvc["stages"][name]["do"]["outs"] == [f"data/{name}/${{item.name}}"], name
    for name in ("calibrate", "gate", "report"):
        assert "archive.yaml" in dvc["stages"][name]["deps"], name
    from pipeline.commands.archive import read_archive

    listed = sorted(v["path"] for v in read_archive(REPO / "archive.yaml").values())
    have = sorted(str(p.relative_to(REPO)) for p in (REPO / "recordings").iterdir() if p.suffix in (".mcap", ".bag"))
    assert listed == have, "archive.yaml is not the recordings folder's: run `armpipe dvc-stages`"


@pytest.mark.slow
def test_dvc_repro_after_adding_a_recording_runs_only_its_stages_and_the_batch_level_ones(tmp_path):
    recs = [_sim(tmp_path / f"lab_{i}.mcap", 60 + i) for i in range(3)]
    work = _fresh_copy(tmp_path / "a", recs[:2])
    batch = {"calibrate", "gate", "split"}
    first = _sh(["dvc", "repro", "split"], work)
    assert _instances(first.stdout) == {f"{s}@lab_{i}" for s in ("ingest", "sync", "locate") for i in (0, 1)} | batch

    shutil.copy2(recs[2], work / "recordings" / recs[2].name)
    added = _sh(["armpipe", "dvc-stages"], work)
    assert "1 new, 0 removed" in added.stdout and "+ lab_2" in added.stdout
    status = _named(_sh(["dvc", "status", "--with-deps", "split"], work).stdout)
    assert status == {"ingest@lab_2", "sync@lab_2", "locate@lab_2", "calibrate", "gate"}, status
    second = _sh(["dvc", "repro", "split"], work)
    assert _instances(second.stdout) == {"ingest@lab_2", "sync@lab_2", "locate@lab_2"} | batch, second.stdout
    assert "up to date" in _sh(["dvc", "status", "--with-deps", "split"], work).stdout

    # the same samples and splits as `armpipe run` over all three
    _sh(["armpipe", "run", "recordings", "--params", "params.yaml", "--out", "runout", "--skip-train"], work)
    for name in (
        "samples.parquet",
        "dwells.parquet",
        "splits/train.parquet",
        "splits/val.parquet",
        "splits/test.parquet",
    ):
        assert (work / "runout" / name).read_bytes() == (work / "data" / name).read_bytes(), name

    # a detect threshold re-runs every recording's stages; a gate param none of them
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["gate"]["allow_rmse"] = 0.02
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    gated = _instances(_sh(["dvc", "repro", "split"], work).stdout)
    assert "gate" in gated and gated <= {"gate", "split"}, gated
    params["detect"]["min_confidence"] = 0.45
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    detected = _instances(_sh(["dvc", "repro", "split"], work).stdout)
    assert {f"ingest@lab_{i}" for i in range(3)} | {f"locate@lab_{i}" for i in range(3)} <= detected, detected

    # a removed recording drops out: its stages go, its folders too, and the batch-level stages run without it
    (work / "recordings" / "lab_0.mcap").unlink()
    removed = _sh(["armpipe", "dvc-stages"], work)
    assert "- lab_0" in removed.stdout and not (work / "data/ingest/lab_0").exists()
    _sh(["dvc", "repro", "split"], work)
    import pandas as pd

    assert set(pd.read_parquet(work / "data/samples.parquet")["recording"]) == {"lab_1", "lab_2"}


def test_the_repository_is_a_dvc_repository_as_cloned() -> None:
    """A clone runs `dvc repro` without `dvc init` first: .dvc/ is committed, analytics off, its cache ignored."""
    tracked = subprocess.run(
        ["git", "ls-files", ".dvc", ".dvcignore"], cwd=REPO, capture_output=True, text=True, check=False
    ).stdout.split()
    if not tracked and not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    assert {".dvc/config", ".dvc/.gitignore", ".dvcignore"} <= set(tracked)
    config = (REPO / ".dvc" / "config").read_text(encoding="utf-8")
    assert "analytics = false" in config
    assert "/cache" in (REPO / ".dvc" / ".gitignore").read_text(encoding="utf-8").split()
    root = _sh([str(VENV_BIN / "dvc"), "root"], REPO)
    assert root.stdout.strip() == "."
