"""``armpipe run --skip-train``, its worker processes and the DVC stage commands never import pandas (issue 26:
pandas and what it pulls in, dateutil and pyarrow.compute, were the largest part of a short run's start-up).

Every process started here carries a ``sitecustomize`` that notes its pid on start and, should anything import
pandas, the pid and the stack that did; pyarrow's own converters (``pa.array``, ``to_numpy``) would, so this
also holds the Arrow code to its buffer-level conversions (pipeline.io.frame)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SITECUSTOMIZE = """
import os, sys, traceback

_LOG = os.environ["ARMPIPE_TEST_IMPORT_LOG"]
with open(_LOG, "a") as f:
    f.write(f"start {os.getpid()}\\n")


class _PandasWatch:
    def find_spec(self, name, path=None, target=None):
        if name == "pandas":
            with open(_LOG, "a") as f:
                f.write(f"pandas {os.getpid()}\\n" + "".join(traceback.format_stack(limit=15)) + "\\n")
        return None


sys.meta_path.insert(0, _PandasWatch())
"""


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    from pipeline.simulate import SimConfig, simulate_session

    folder = tmp_path_factory.mktemp("recs")
    paths = []
    for seed in (5, 6):
        rec = folder / f"short_{seed}.mcap"
        simulate_session(rec, SimConfig(duration_s=1.0, seed=seed, width=320, height=240))
        paths.append(rec)
    return paths


def _watched(tmp_path: Path, **extra: str) -> tuple[dict[str, str], Path]:
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    log = tmp_path / "imports.log"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(ROOT)])
    env["ARMPIPE_TEST_IMPORT_LOG"] = str(log)
    env.update(extra)
    return env, log


def _armpipe(args: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "pipeline", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode in (0, 3), res.stderr  # 3: a recording failed; none should, but pandas is the point


def _processes(log: Path) -> tuple[set[str], str]:
    text = log.read_text() if log.is_file() else ""
    started = {line.split()[1] for line in text.splitlines() if line.startswith("start ")}
    return started, text


def test_armpipe_run_and_its_workers_never_import_pandas(tmp_path, recordings):
    folder = tmp_path / "recs"
    folder.mkdir()
    for rec in recordings:
        (folder / rec.name).symlink_to(rec)
    env, log = _watched(tmp_path, ARMPIPE_WORKERS="2")  # two spawned workers read the recordings
    out = tmp_path / "out"
    _armpipe(["run", str(folder), "--params", "params.yaml", "--skip-train", "--out", str(out)], env)
    assert (out / "samples.parquet").is_file() and (out / "qa" / "report.html").is_file()
    started, text = _processes(log)
    assert len(started) >= 3, text  # the watch ran in the command and in both workers
    assert "pandas " not in text, text
    # the same again from the cache (its entries read back instead of the recordings)
    log.unlink()
    _armpipe(["run", str(folder), "--params", "params.yaml", "--skip-train", "--out", str(out)], env)
    started, text = _processes(log)
    assert started and "pandas " not in text, text


def test_the_dvc_stage_commands_never_import_pandas(tmp_path, recordings):
    env, log = _watched(tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    params = str(ROOT / "params.yaml")
    rec = recordings[0]
    data = work / "data"
    common = ["--params", params]
    _armpipe(["ingest", str(rec), *common, "--out", str(data / "ingest")], env, work)
    for stage in ("sync", "locate"):
        _armpipe(
            [stage, "--ingest", str(data / "ingest"), "--recording", rec.stem, *common, "--out", str(data / stage)],
            env,
            work,
        )
    stages = ["--ingest", str(data / "ingest"), "--sync", str(data / "sync"), "--locate", str(data / "locate")]
    _armpipe(["calibrate", *stages, *common, "--out", str(data)], env, work)
    gate = [*stages, "--calibration", str(data / "calibration")]
    _armpipe(["gate", *gate, *common, "--out", str(data / "gated.parquet")], env, work)
    _armpipe(["split", "--samples", str(data / "gated.parquet"), *common, "--out", str(data)], env, work)
    _armpipe(["report", "--data", str(data), *common, "--out", str(work / "qa")], env, work)
    assert (data / "samples.parquet").is_file() and (work / "qa" / "report.html").is_file()
    started, text = _processes(log)
    assert len(started) >= 7, text  # one process per command, each watched
    assert "pandas " not in text, text
