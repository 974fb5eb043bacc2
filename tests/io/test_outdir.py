"""--out is checked before any work and locked while a run writes into it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.errors import ConfigError
from pipeline.io.outdir import LOCK_NAME, check_out_dir, out_dir_lock

ROOT = Path(__file__).resolve().parents[2]
ARMPIPE = str(Path(sys.executable).parent / "armpipe")
SAMPLE = ROOT / "recordings" / "lab_session_demo.mcap"


def _run(out: str, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [ARMPIPE, "run", str(SAMPLE), "--params", str(ROOT / "params.yaml"), "--out", out, "--skip-train"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )


def test_out_that_is_a_file_is_refused(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("mine")
    with pytest.raises(ConfigError, match="not a directory"):
        check_out_dir(target)


def test_out_inside_an_input_is_refused(tmp_path):
    bag = tmp_path / "session_rosbag2"
    bag.mkdir()
    with pytest.raises(ConfigError, match="the input"):
        check_out_dir(bag / "out", [bag])
    with pytest.raises(ConfigError, match="the input"):
        check_out_dir(bag, [bag])


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_out_not_writable_is_refused(tmp_path):
    locked = tmp_path / "ro"
    locked.mkdir(mode=0o555)
    with pytest.raises(ConfigError, match="not writable"):
        check_out_dir(locked / "out")


def test_out_where_nothing_can_be_created_is_refused_even_for_root(tmp_path):
    """/proc says yes to root's access() but refuses the mkdir: one line, exit 2, not an internal error."""
    with pytest.raises(ConfigError, match=r"^/proc/armpipe_out: --out is not writable \(/proc"):
        check_out_dir(Path("/proc/armpipe_out"))
    assert check_out_dir(tmp_path / "new" / "out") == tmp_path / "new" / "out"
    assert list(tmp_path.iterdir()) == []  # the write probe leaves nothing behind


def test_a_second_run_into_a_locked_out_is_refused_and_a_dead_runs_lock_is_taken_over(tmp_path):
    out = tmp_path / "out"
    with out_dir_lock(out) as lock:
        assert lock.is_file()
        with pytest.raises(ConfigError, match="another armpipe run"), out_dir_lock(out):
            pass
    assert not (out / LOCK_NAME).exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    import socket

    (out / LOCK_NAME).write_text(f"{socket.gethostname()}:{dead.stdout.strip()}\n")
    with out_dir_lock(out) as lock:  # the killed run's lock did not block: it is this run's now
        assert lock.read_text().strip() == f"{socket.gethostname()}:{os.getpid()}"
    assert not (out / LOCK_NAME).exists()


def test_cli_refuses_bad_out_in_one_line_exit_2_before_reading(tmp_path):
    (tmp_path / "file").write_text("x")
    for out, message in (("", "--out is empty"), ("file", "not a directory")):
        res = _run(out, tmp_path)
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], res.stderr
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / LOCK_NAME).write_text(f"{os.uname().nodename}:{os.getpid()}\n")  # this test is alive
    res = _run("busy", tmp_path)
    assert res.returncode == 2 and "another armpipe run" in res.stderr
    assert sorted(p.name for p in (tmp_path / "busy").iterdir()) == [LOCK_NAME]
