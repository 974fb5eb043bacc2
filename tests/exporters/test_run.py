"""pipeline.exporters (the run they read, exporters._run): a moved recording, a missing export library and an
output that is an input are each one line, never a traceback or an overwritten file."""

from __future__ import annotations

import shutil
import sys

import pytest
from armpipe_process import run_armpipe


def test_a_moved_recording_is_one_line_naming_it_and_exit_2(run_dir, tmp_path):
    moved = tmp_path / "elsewhere"
    shutil.copytree(run_dir, moved / "RUN")
    res = run_armpipe("export", "foxglove", moved / "RUN", tmp_path / "o.mcap", cwd=tmp_path)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert "recording X is missing or was moved" in res.stderr and "X.mcap" in res.stderr
    assert "--recordings DIR" in res.stderr  # how to point at the new place (tested below)


def test_a_missing_export_library_is_one_error_naming_the_install_command(monkeypatch, tmp_path):
    from pipeline.exporters import ExportError
    from pipeline.exporters.foxglove import export_foxglove
    from pipeline.exporters.lerobot import import_lerobot_dataset

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove now raises ImportError
    with pytest.raises(ExportError, match=r"the Foxglove SDK is not installed .*pip install 'armpipe\[export\]'"):
        export_foxglove(tmp_path, tmp_path / "o.mcap", None)
    monkeypatch.setitem(sys.modules, "lerobot.datasets.lerobot_dataset", None)
    with pytest.raises(ExportError, match=r"LeRobot is not installed .*bash scripts/install_lerobot.sh"):
        import_lerobot_dataset()


def test_an_export_never_writes_over_a_recording_or_file_it_reads(run_dir, tmp_path):
    recording = run_dir.parent / "X.mcap"
    before = recording.read_bytes()
    (tmp_path / "link.mcap").symlink_to(recording)
    for out in (recording, tmp_path / "link.mcap", run_dir / "samples.parquet"):
        res = run_armpipe("export", "foxglove", run_dir, out, cwd=tmp_path)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
        assert "is the input" in res.stderr and "never written" in res.stderr
    assert recording.read_bytes() == before
