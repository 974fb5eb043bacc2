"""Atomic writes: outputs honour the umask, and the clean-up sweep deletes only armpipe's own dead temporaries."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.io.atomic import (
    _host_tag,
    apply_umask_mode,
    atomic_path,
    current_umask,
    remove_stale_temporaries,
    temp_prefix,
    write_bytes_atomic,
)


@pytest.fixture
def umask():
    """Set the process umask for one test and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(old)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664), (0o077, 0o600)])
def test_outputs_get_the_mode_the_umask_gives(tmp_path, umask, mask, mode):
    umask(mask)
    assert current_umask() == mask
    target = write_bytes_atomic(tmp_path / "out" / "samples.parquet", b"x")
    assert stat.S_IMODE(target.stat().st_mode) == mode


def test_parquet_outputs_are_0644_under_umask_022(tmp_path, umask):
    import pandas as pd

    from pipeline.io.tables import empty_frame, write_parquet

    umask(0o022)
    frame: pd.DataFrame = empty_frame("samples")
    path = write_parquet(frame, tmp_path / "samples.parquet", "samples")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_a_staged_folder_gets_the_umask_modes(tmp_path, umask):
    import tempfile

    umask(0o022)
    staged = Path(tempfile.mkdtemp(dir=tmp_path))  # 0700, as mkdtemp makes it
    (staged / "sub").mkdir()
    fd, name = tempfile.mkstemp(dir=staged / "sub")  # 0600
    os.close(fd)
    apply_umask_mode(staged)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in [staged, staged / "sub", Path(name)]}
    assert modes == {staged.name: 0o755, "sub": 0o755, Path(name).name: 0o644}


def test_temporaries_carry_the_marker_host_and_pid(tmp_path):
    with atomic_path(tmp_path / "report.html") as tmp:
        assert tmp.name.startswith(f".report.html.armpipe-{_host_tag()}-{os.getpid()}-")
        assert tmp.name.endswith(".tmp")
        tmp.write_text("x", encoding="utf-8")
        assert remove_stale_temporaries(tmp_path) == 0  # this process is alive: its temporary stays
        assert tmp.exists()
    assert (tmp_path / "report.html").read_text(encoding="utf-8") == "x"
    assert not list(tmp_path.glob(".*.tmp"))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _temp_name(target: str, pid: int, host: str | None = None) -> str:
    return f".{target}.armpipe-{host or _host_tag()}-{pid}-ab12_x9.tmp"


def test_the_sweep_deletes_only_armpipes_dead_temporaries_within_its_layout(tmp_path):
    dead = _dead_pid()
    out = tmp_path / "out"
    (out / "ingest" / "rec").mkdir(parents=True)
    (out / "qa").mkdir()
    stale = [
        out / _temp_name("samples.parquet", dead),
        out / "qa" / _temp_name("report.html", dead),
        out / "ingest" / "rec" / _temp_name("frames.parquet", dead),
    ]
    kept = [
        out / ".notes.tmp",  # the user's own hidden temporary
        out / "qa" / ".draft.txt.tmp",
        out / _temp_name("live.parquet", os.getppid()),  # a live process's temporary
        out / _temp_name("other.parquet", dead, host="0badf00d" if _host_tag() != "0badf00d" else "0badf00e"),
        out / f"{temp_prefix('mine.json')}zz.tmp",  # this process's own
    ]
    deep = out / "ingest" / "rec" / "deeper"
    deep.mkdir()
    kept.append(deep / _temp_name("x.parquet", dead))  # below armpipe's layout: never walked into
    elsewhere = tmp_path / "home"
    elsewhere.mkdir()
    kept.append(elsewhere / _temp_name("y.parquet", dead))
    (out / "link").symlink_to(elsewhere, target_is_directory=True)  # symlinked folders are not followed
    for p in stale + kept:
        p.write_bytes(b"half")
    assert remove_stale_temporaries(out) == len(stale)
    assert [p for p in stale if p.exists()] == []
    assert [p for p in kept if not p.exists()] == []


def test_the_sweep_of_a_missing_folder_is_a_no_op(tmp_path):
    assert remove_stale_temporaries(tmp_path / "absent") == 0
    assert remove_stale_temporaries(Path(tmp_path / "absent"), max_depth=0) == 0


def test_an_output_where_nothing_can_be_created_is_one_line_naming_it(tmp_path):
    """/proc refuses every new file, even root's (whose access() says yes): an OutputError naming the output
    (exit 1, one line), not an internal error at mkstemp; the probe of a good folder leaves nothing behind."""
    from pipeline.errors import OutputError
    from pipeline.io.atomic import check_writable_beside, write_bytes_atomic

    with pytest.raises(OutputError, match=r"^/proc/armpipe\.bin: cannot be written \("):
        write_bytes_atomic("/proc/armpipe.bin", b"x")
    with pytest.raises(OutputError, match=r"^/proc/armpipe/x\.mcap: cannot be written \("):
        check_writable_beside("/proc/armpipe/x.mcap")
    check_writable_beside(tmp_path / "new" / "x.mcap")
    assert [p.name for p in tmp_path.rglob("*")] == ["new"]
