"""pipeline.commands.archive (`armpipe dvc-stages`): archive.yaml lists one DVC stage instance per recording under
a key DVC accepts, is rewritten only when it changes, and a recording that is gone loses its data/ folders."""

from __future__ import annotations

import yaml

from pipeline.commands.archive import HEADER, read_archive, stage_key, write_archive
from pipeline.params import params_from_dict


def test_stage_keys_are_the_names_dvc_accepts_and_never_shared():
    assert stage_key("lab_session-2") == "lab_session-2"
    dotted, underscored = stage_key("lab.session 2"), stage_key("lab_session_2")
    assert dotted.startswith("lab_session_2-") and len(dotted) == len("lab_session_2-") + 8
    assert dotted != underscored == "lab_session_2"
    assert stage_key("lab.session 2") == dotted  # stable


def test_archive_yaml_follows_the_recordings_folder_and_drops_a_removed_recordings_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    recs = tmp_path / "recordings"
    (recs / "bags").mkdir(parents=True)
    for name in ("lab_a.mcap", "bags/lab b.bag"):
        (recs / name).write_bytes(b"")  # named recordings; their bytes are read by the stages, not here
    (recs / "lab_c").mkdir()
    (recs / "lab_c" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    params = params_from_dict({"recordings": "recordings"}, base_dir=tmp_path)

    added, removed, kept = write_archive(params)
    text = (tmp_path / "archive.yaml").read_text(encoding="utf-8")
    assert text.startswith(HEADER) and (added, removed, kept) == (["lab b", "lab_a", "lab_c"], [], [])
    archive = read_archive()
    assert archive == yaml.safe_load(text)["archive"]
    assert archive[stage_key("lab b")] == {"name": "lab b", "path": "recordings/bags/lab b.bag"}
    assert archive["lab_c"] == {"name": "lab_c", "path": "recordings/lab_c"}

    inode = (tmp_path / "archive.yaml").stat().st_ino
    assert write_archive(params) == ([], [], ["lab b", "lab_a", "lab_c"])
    assert (tmp_path / "archive.yaml").stat().st_ino == inode  # unchanged: not replaced (DVC sees no change)

    for stage in ("ingest", "sync", "locate"):
        for name in ("lab_a", "lab_c"):
            (tmp_path / "data" / stage / name).mkdir(parents=True)
    (recs / "lab_a.mcap").unlink()
    assert write_archive(params) == ([], ["lab_a"], ["lab b", "lab_c"])
    assert "lab_a" not in read_archive()
    for stage in ("ingest", "sync", "locate"):
        assert sorted(p.name for p in (tmp_path / "data" / stage).iterdir()) == ["lab_c"]


def test_a_dangling_link_or_a_fifo_is_left_out_of_archive_yaml_and_said(tmp_path, monkeypatch, caplog):
    """DVC refuses a stage whose dependency is missing (and would block hashing a FIFO): `run` reports such an
    entry as a failed recording, dvc-stages leaves it out with a warning naming it."""
    import logging
    import os

    monkeypatch.chdir(tmp_path)
    recs = tmp_path / "recordings"
    recs.mkdir()
    (recs / "lab_a.mcap").write_bytes(b"")
    os.symlink(tmp_path / "unmounted" / "lab_b.mcap", recs / "lab_b.mcap")
    os.mkfifo(recs / "lab_c.bag")
    params = params_from_dict({"recordings": "recordings"}, base_dir=tmp_path)
    with caplog.at_level(logging.WARNING, logger="pipeline.commands.archive"):
        assert write_archive(params) == (["lab_a"], [], [])
    assert list(read_archive()) == ["lab_a"]
    said = sorted(r.getMessage() for r in caplog.records)
    assert said == [
        f"{recs / 'lab_b.mcap'}: a symbolic link whose target does not exist: left out of archive.yaml",
        f"{recs / 'lab_c.bag'}: not a regular file: left out of archive.yaml",
    ]
