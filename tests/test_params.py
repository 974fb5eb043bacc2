"""The typed config: params.yaml equals the defaults, every bad value is found at load, all at once."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.errors import ConfigError
from pipeline.params import Params, defaults, load_params, params_from_dict

ROOT = Path(__file__).resolve().parents[1]
ARMPIPE = str(Path(sys.executable).parent / "armpipe")


def test_params_yaml_says_exactly_the_defaults():
    assert yaml.safe_load((ROOT / "params.yaml").read_text()) == defaults()


def test_sections_are_typed_and_frozen():
    p = load_params(ROOT / "params.yaml")
    assert p.sync.max_joint_gap_s == 0.1 and p.gate.allow_rmse == 0.025
    assert p.split.fractions.as_dict() == {"train": 0.8, "val": 0.1, "test": 0.1}
    assert p.camera.world_to_camera_link.xyz == (0.0, 0.018, 0.435)
    assert p.train.hidden == (256, 256, 256, 256)
    with pytest.raises(AttributeError):
        p.sync.max_joint_gap_s = 1.0  # type: ignore[misc]


BAD_VALUES = [
    ({"sync": {"max_joint_gap_s": math.nan}}, "sync.max_joint_gap_s must be finite"),
    ({"sync": {"pairing_window_s": -1.0}}, "sync.pairing_window_s must be > 0"),
    ({"sync": {"camera_time_offset_s": "soon"}}, "sync.camera_time_offset_s must be"),
    ({"gate": {"allow_rmse": "x"}}, "gate.allow_rmse must be a number"),
    ({"gate": {"x_range": math.inf}}, "gate.x_range must be finite"),
    ({"gate": {"model": "fancy"}}, "gate.model must be one of nominal, calibrated"),
    ({"camera": {"world_to_camera_link": {"xyz": ["a", 0, 0]}}}, "camera.world_to_camera_link.xyz[0] must be a number"),
    ({"camera": {"world_to_camera_link": {"xyz": [0, 0]}}}, "camera.world_to_camera_link.xyz must have 3 entries"),
    ({"camera": {"source": "guess"}}, "camera.source must be one of"),
    ({"detect": {"core_min_value": 999}}, "detect.core_min_value"),
    ({"detect": {"min_confidence": "high"}}, "detect.min_confidence must be a number"),
    ({"depth": {"window_px": 20}}, "depth.window_px"),
    ({"split": {"fractions": {"train": 0.5, "val": 0.1, "test": 0.1}}}, "split.fractions must sum to 1"),
    ({"split": {"seed": 1.5}}, "split.seed must be an integer"),
    ({"train": {"epochs": 0}}, "train.epochs must be >= 1"),
    ({"train": {"hidden": []}}, "train.hidden must not be empty"),
    ({"train": {"activation": "sigmoid"}}, "train.activation must be one of"),
    ({"topics": {"color": ""}}, "topics.color must not be empty"),
    ({"sync": {"bogus": 1}}, "unknown key sync.bogus"),
    ({"nonsense": {}}, "unknown section 'nonsense'"),
    ({"gate": [1, 2]}, "gate must be a mapping"),
]


@pytest.mark.parametrize(("override", "message"), BAD_VALUES, ids=[m for _, m in BAD_VALUES])
def test_every_bad_value_is_a_config_error_naming_the_key(override, message):
    with pytest.raises(ConfigError, match="invalid params") as info:
        params_from_dict(override, base_dir=ROOT)
    assert message in str(info.value)


def test_all_problems_are_reported_together():
    merged: dict = {}
    for override, _ in BAD_VALUES[:6]:
        for section, values in override.items():
            merged.setdefault(section, {}).update(values)
    with pytest.raises(ConfigError) as info:
        params_from_dict(merged, base_dir=ROOT)
    text = str(info.value)
    for _, message in BAD_VALUES[:6]:
        if "max_joint_gap_s" in message or "pairing" in message or "gate." in message:
            assert message in text


def test_defaults_load_without_a_file():
    assert isinstance(load_params(None), Params)


def test_bad_params_exit_2_in_one_line_before_any_recording_is_read(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({**defaults(), "gate": {"allow_rmse": float("nan"), "x_range": 1.0}}))
    missing = tmp_path / "never_opened.mcap"  # does not exist: a params error must come first
    res = subprocess.run(
        [ARMPIPE, "run", str(missing), "--params", str(params), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "gate.allow_rmse must be finite" in lines[0] and str(params) in lines[0]
    assert not (tmp_path / "out").exists()
