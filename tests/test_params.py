"""The typed config: params.yaml equals the defaults, every bad value is found at load, all at once."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
import yaml

from pipeline.errors import ConfigError
from pipeline.params import (
    CalibrateParams,
    CameraParams,
    DepthParams,
    DetectParams,
    GateParams,
    Params,
    QaParams,
    SeedRecipe,
    SplitFractions,
    SplitParams,
    SyncParams,
    TrainParams,
    defaults,
    load_params,
    params_from_dict,
)

ROOT = Path(__file__).resolve().parents[1]
ARMPIPE = str(Path(sys.executable).parent / "armpipe")


def test_params_yaml_says_exactly_the_defaults():
    assert yaml.safe_load((ROOT / "params.yaml").read_text()) == defaults()


def test_sections_are_typed_and_frozen():
    p = load_params(ROOT / "params.yaml")
    assert p.sync.max_joint_gap_s == 0.1 and p.gate.allow_rmse == "auto"
    assert p.split.fractions.as_dict() == {"train": 0.8, "val": 0.1, "test": 0.1}
    assert p.camera.world_to_camera_link.xyz == (0.0, 0.018, 0.435)
    assert p.train.hidden == (64, 64)
    with pytest.raises(AttributeError):
        p.sync.max_joint_gap_s = 1.0  # type: ignore[misc]


BAD_VALUES = [
    ({"sync": {"max_joint_gap_s": math.nan}}, "sync.max_joint_gap_s must be finite"),
    ({"sync": {"pairing_window_s": -1.0}}, "sync.pairing_window_s must be > 0"),
    ({"sync": {"camera_time_offset_s": "soon"}}, "sync.camera_time_offset_s must be"),
    ({"gate": {"allow_rmse": "x"}}, "gate.allow_rmse must be a number or one of auto, got 'x'"),
    ({"sync": {"camera_time_offset_s": "later"}}, "sync.camera_time_offset_s must be a number or one of calibrated"),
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
    ({"topics": {"depth": "/camera/color/image_raw"}}, "topics.depth names the same topic as topics.color"),
    ({"sync": {"bogus": 1}}, "unknown key sync.bogus"),
    ({"nonsense": {}}, "unknown section 'nonsense'"),
    ({"gate": [1, 2]}, "gate must be a mapping"),
]


@pytest.mark.parametrize(("override", "message"), BAD_VALUES, ids=[m for _, m in BAD_VALUES])
def test_every_bad_value_is_a_config_error_naming_the_key(override, message):
    with pytest.raises(ConfigError, match="invalid params") as info:
        params_from_dict(override, base_dir=ROOT)
    assert message in str(info.value)


def test_exponent_notation_is_a_number_in_a_params_file(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("sync: {max_joint_gap_s: 1e-1}\ngate: {allow_rmse: 25e-3, x_range: 1E0}\n", encoding="utf-8")
    p = load_params(path)
    assert (p.sync.max_joint_gap_s, p.gate.allow_rmse, p.gate.x_range) == (0.1, 0.025, 1.0)


def test_all_problems_are_reported_together():
    merged: dict = {}
    for override, _ in BAD_VALUES[:6]:
        for section, values in override.items():
            merged.setdefault(section, {}).update(values)
    merged["detect"] = {"window_px": 2, "bogus": 1}
    with pytest.raises(ConfigError) as info:
        params_from_dict(merged, base_dir=ROOT)
    text = str(info.value)
    assert "\n" not in text
    for _, message in BAD_VALUES[:6]:
        assert message in text
    assert "detect.window_px must be >= 3, got 2" in text and "unknown key detect.bogus" in text


def test_defaults_load_without_a_file_relative_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = load_params(None)
    assert p == Params(base_dir=tmp_path) and p.source is None
    assert p.raw == defaults() and p.recordings_path == tmp_path / "recordings"


def test_sections_built_in_code_are_checked_like_params_yaml():
    """One checker: a section constructed directly fails on what params.yaml would fail on."""
    with pytest.raises(ConfigError, match=r"^sync\.max_joint_gap_s must be > 0.0, got -1$"):
        SyncParams(max_joint_gap_s=-1)
    with pytest.raises(ConfigError, match=r"detect\.track_window_px must be 0 \(no tracking\) or >= 16, got 8"):
        DetectParams(track_window_px=8)
    with pytest.raises(ConfigError, match=r"^depth\.min_m must be < depth\.max_m, got 2.0 and 1.0$"):
        DepthParams(min_m=2.0, max_m=1.0)
    with pytest.raises(ConfigError, match=r"^split\.fractions must sum to 1$"):
        SplitParams(fractions=SplitFractions(train=0.5))
    with pytest.raises(ConfigError, match=r"train\.seed_recipe\.epochs must be >= 1, got 0"):
        TrainParams(seed_recipe=SeedRecipe(epochs=0))
    with pytest.raises(ConfigError, match=r"calibrate\.holdout_fraction must be < 1.0, got 1.0"):
        CalibrateParams(holdout_fraction=1.0)
    with pytest.raises(ConfigError, match=r"^camera\.world_to_camera_link must be a mapping"):
        CameraParams(world_to_camera_link=(0, 0, 0))  # type: ignore[arg-type]


def test_one_section_from_its_mapping():
    assert DetectParams.from_mapping({"window_px": 9}) == DetectParams(window_px=9)
    assert QaParams.from_mapping(None) == QaParams()
    assert CalibrateParams.from_mapping({"fit": ["camera"]}).fit == ("camera",)
    with pytest.raises(ConfigError, match=r"^invalid params: depth must be a mapping, got 3$"):
        DepthParams.from_mapping(3)
    with pytest.raises(
        ConfigError,
        match=r"unknown key gate\.allow \(known: allow_rmse, bound_by_residuals, model, neighbour_check, x_range\); "
        r"gate\.x_range must be a number",
    ):
        GateParams.from_mapping({"allow": 1, "x_range": "far"})


def test_an_empty_section_takes_its_defaults():
    assert params_from_dict(yaml.safe_load("qa:\ncalibrate:\n"), base_dir=ROOT) == Params(base_dir=ROOT)


def test_ints_are_read_as_floats_where_a_float_is_declared():
    p = params_from_dict({"gate": {"allow_rmse": 1, "x_range": 2}, "sync": {"camera_time_offset_s": 0}}, ROOT)
    for value in (p.gate.allow_rmse, p.gate.x_range, p.sync.camera_time_offset_s):
        assert type(value) is float
    assert p.camera.world_to_camera_link.xyz == (0.0, 0.018, 0.435)
    moved = params_from_dict({"camera": {"world_to_camera_link": {"xyz": [1, 0, 0]}}}, ROOT)
    assert [type(v) for v in moved.camera.world_to_camera_link.xyz] == [float] * 3


def test_train_choices_are_the_models_own():
    from pipeline.learning.models import ACTIVATIONS, ARCHITECTURES

    checks = {f.name: f.metadata["check"]["choices"] for f in fields(TrainParams) if "check" in f.metadata}
    assert set(checks["activation"]) == set(ACTIVATIONS) and set(checks["architecture"]) == set(ARCHITECTURES)


def test_loading_params_imports_no_vision_numerics_or_tables():
    """params.yaml is read (CLI, DVC stages) without OpenCV, torch or pandas being imported."""
    code = (
        "import sys; from pipeline.params import load_params; load_params('params.yaml'); "
        "print(','.join(m for m in ('cv2', 'torch', 'pandas') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""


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


def test_params_defaults_match_the_contract_and_robot_path_is_relative_to_the_file(tmp_path):
    p = load_params("params.yaml")
    # the CONTRACT's keys; allow_rmse is "auto" since issue 23 (the calibrated arm's gate from its held-out
    # residuals, the CONTRACT's 0.025 against the nominal arm), and a number is still metres
    assert (p.gate.allow_rmse, p.gate.x_range) == ("auto", 1.0)
    from pipeline.params import NOMINAL_ALLOW_RMSE_M, allow_rmse_m

    assert allow_rmse_m(p.gate) == NOMINAL_ALLOW_RMSE_M == 0.025
    numbered = tmp_path / "n.yaml"
    numbered.write_text("gate: {allow_rmse: 0.025}\n", encoding="utf-8")
    assert load_params(numbered).gate.allow_rmse == 0.025
    assert p.sync.max_joint_gap_s == 0.1
    assert p.split.fractions.as_dict() == {"train": 0.8, "val": 0.1, "test": 0.1}
    assert p.robot_path.name == "hex7bot_left.yaml" and p.robot_path.is_absolute()
    other = tmp_path / "p.yaml"
    other.write_text("robot: robots/x.yaml\n", encoding="utf-8")
    assert load_params(other).robot_path == tmp_path / "robots" / "x.yaml"


def test_bad_params_are_reported_together(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        yaml.safe_dump({"gate": {"allow_rmse": -1}, "split": {"fractions": {"train": 0.9, "val": 0.3, "test": 0.1}}}),
        encoding="utf-8",
    )
    with pytest.raises(ConfigError) as info:
        load_params(path)
    assert "gate.allow_rmse must be > 0" in str(info.value)
    assert "split.fractions must sum to 1" in str(info.value)


def test_missing_params_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"nope.yaml: cannot read params file"):
        load_params(tmp_path / "nope.yaml")
