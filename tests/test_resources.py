"""pipeline.resources: a checkout reads its top-level data files (never the working directory's); a robot path
that is not there but names a bundled robot loads the bundled copy; missing ones are one-line errors. The wheel's
own copy is tested in test_packaging.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pipeline import resources
from pipeline.errors import ConfigError
from pipeline.geometry.robot import load_robot

REPO = Path(__file__).resolve().parents[1]


def test_a_checkout_reads_its_top_level_data_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a working directory with a robots/ of its own must not matter
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "hex7bot_left.yaml").write_text("not: a robot\n", encoding="utf-8")
    assert Path(str(resources.resource_root())) == REPO
    assert resources.schema_text("samples") == (REPO / "schemas" / "samples.yaml").read_text(encoding="utf-8")
    assert resources.bundled_robot_names() == sorted(p.stem for p in (REPO / "robots").glob("*.yaml"))
    assert {"hex7bot_left", "hex7bot_right"} <= set(resources.bundled_robot_names())
    assert resources.bundled_robot_path("hex7bot_right") == REPO / "robots" / "hex7bot_right.yaml"
    assert set(resources.schema_names()) >= {"samples", "truth"}


def test_a_missing_bundled_robot_path_loads_the_bundled_copy(tmp_path):
    robot = load_robot(tmp_path / "elsewhere" / "robots" / "hex7bot_left.yaml")
    assert robot.source == str(REPO / "robots" / "hex7bot_left.yaml")
    assert robot.joint_names[0] == "joint_1"
    assert resources.resolve_robot_path("robots/hex7bot_left.yaml", tmp_path) == REPO / "robots" / "hex7bot_left.yaml"
    mine = tmp_path / "robots" / "hex7bot_left.yaml"  # a lab's own file of that name wins where it exists
    mine.parent.mkdir()
    shutil.copyfile(REPO / "robots" / "hex7bot_left.yaml", mine)
    assert resources.resolve_robot_path("robots/hex7bot_left.yaml", tmp_path) == mine
    assert load_robot(mine).source == str(mine)


def test_a_missing_robot_that_is_not_bundled_is_a_one_line_error(tmp_path):
    with pytest.raises(ConfigError, match=r"robots/arm9\.yaml: cannot read robot file"):
        load_robot(tmp_path / "robots" / "arm9.yaml")
    with pytest.raises(FileNotFoundError, match="no bundled robot 'arm9'"):
        resources.bundled_robot_path("arm9")
    with pytest.raises(FileNotFoundError, match="no table schema 'nope'"):
        resources.schema_text("nope")
