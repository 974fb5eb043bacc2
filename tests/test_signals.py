"""SIGTERM (to the process) and Ctrl-C (SIGINT to its process group) stop `armpipe run` and its workers
within seconds: one line, no traceback, no orphan."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
ARMPIPE = str(Path(sys.executable).parent / "armpipe")
SAMPLE = ROOT / "recordings" / "lab_session_demo.mcap"


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "Ctrl-C"])
def test_a_signal_stops_the_run_and_its_workers(tmp_path, sig, code):
    for name in ("a", "b"):
        shutil.copy2(SAMPLE, tmp_path / f"session_{name}.mcap")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            ARMPIPE,
            "run",
            str(tmp_path / "session_a.mcap"),
            str(tmp_path / "session_b.mcap"),
            "--out",
            str(out),
            "--params",
            str(ROOT / "params.yaml"),
            "--skip-train",
            "--no-progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell job has
        env={**os.environ, "ARMPIPE_WORKERS": "2"},  # two small recordings would otherwise run in this process
    )
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + 120
    workers: list[psutil.Process] = []
    while time.monotonic() < deadline and proc.poll() is None:  # wait until the worker pool is running
        workers = [c for c in parent.children(recursive=True) if "spawn" in " ".join(c.cmdline())]
        if len(workers) >= 2:
            break
        time.sleep(0.1)
    assert len(workers) >= 2 and proc.poll() is None, "the run ended before its workers started"
    time.sleep(0.5)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # what Ctrl-C in a terminal does: the run and its workers all get it
    else:
        proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == code, stderr
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"workers still running: {alive}"
    assert not list(out.rglob("*.tmp")) if out.exists() else True
