"""Robot descriptions and params are validated on load, with every problem in one clear message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.errors import ConfigError
from pipeline.geometry.robot import load_robot
from pipeline.params import load_params


def _robot_dict():
    return yaml.safe_load(open("robots/hex7bot_left.yaml", encoding="utf-8"))


def _write(tmp_path, data, name="robot.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


def test_bundled_robots_load_with_six_named_joints():
    for f in ("robots/hex7bot_left.yaml", "robots/hex7bot_right.yaml"):
        robot = load_robot(f)
        assert robot.joint_names == tuple(f"joint_{i}" for i in range(1, 7))


def test_the_robot_model_is_optional_kept_apart_from_the_arms_name_and_written_back(tmp_path):
    robot = load_robot("robots/hex7bot_left.yaml")
    assert (robot.name, robot.model) == ("left_arm", "hex7bot")
    assert load_robot(_write(tmp_path, robot.to_dict(), "again.yaml")).model == "hex7bot"
    data = _robot_dict()
    del data["model"]
    assert load_robot(_write(tmp_path, data, "plain.yaml")).model is None  # files without it still load
    data["model"] = 7
    with pytest.raises(ConfigError, match="model must be a non-empty string, got 7"):
        load_robot(_write(tmp_path, data, "bad.yaml"))


def test_robot_with_five_joints_is_rejected_naming_the_file(tmp_path):
    data = _robot_dict()
    data["joints"] = data["joints"][:5]
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=r"robot.yaml: invalid robot description: expected 6 joints, found 5"):
        load_robot(path)


def test_robot_problems_are_gathered_into_one_message(tmp_path):
    data = _robot_dict()
    data["dh_convention"] = "standard"
    data["joints"][2]["lower"], data["joints"][2]["upper"] = 1.0, -1.0
    del data["joints"][4]["alpha"]
    del data["tool"]
    with pytest.raises(ConfigError) as info:
        load_robot(_write(tmp_path, data))
    msg = str(info.value)
    assert "unknown dh_convention 'standard'" in msg
    assert "joint_3 has lower 1.0 > upper -1.0" in msg
    assert "joint 5 missing key(s) alpha" in msg
    assert "missing key 'tool'" in msg
    assert "\n" not in msg


def test_non_finite_numbers_are_errors(tmp_path):
    data = _robot_dict()
    data["tool"]["xyz"][2] = float("nan")
    data["base"]["xyz"][0] = float("inf")
    data["joints"][1]["d"] = float("-inf")
    with pytest.raises(ConfigError) as info:
        load_robot(_write(tmp_path, data))
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path / 'robot.yaml'}: invalid robot description: ")
    assert "joint_2.d must be finite, got -inf" in msg
    assert "tool.xyz[2] must be finite, got nan" in msg
    assert "base.xyz[0] must be finite, got inf" in msg
    assert "\n" not in msg


def test_nan_written_as_yaml_nan_is_refused(tmp_path):
    text = Path("robots/hex7bot_left.yaml").read_text(encoding="utf-8")
    path = tmp_path / "r.yaml"
    path.write_text(text.replace("tool: {xyz: [0.0, 0.0, 0.08]", "tool: {xyz: [0.0, .nan, 0.08]"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"r\.yaml: invalid robot description: tool\.xyz\[1\] must be finite"):
        load_robot(path)


def test_unknown_keys_and_wrong_types_are_all_reported_at_once(tmp_path):
    data = _robot_dict()
    data["colour"] = "red"  # unknown top-level key
    data["joints"][0]["alpah"] = 0.0  # a typo: unknown joint key
    data["joints"][1]["a"] = "0.12"  # a string, not a number
    data["joints"][2]["upper"] = True  # a bool is not a number
    data["joints"][3]["name"] = 4  # a name must be a string
    data["tool"]["xyz"] = [0.0, 0.08]  # two numbers
    data["base"]["rpy_deg"] = [0, 0, 90]  # unknown pose key
    data["name"] = ""
    with pytest.raises(ConfigError) as info:
        load_robot(_write(tmp_path, data))
    msg = str(info.value)
    for expected in (
        "unknown key(s) 'colour'",
        "joint 1 has unknown key(s) 'alpah'",
        "joint_2.a must be a number, got '0.12'",
        "joint_3.upper must be a number, got True",
        "joint 4 name must be a non-empty string, got 4",
        "tool.xyz must be a list of 3 numbers, got [0.0, 0.08]",
        "'base' has unknown key(s) 'rpy_deg'",
        "name must be a non-empty string, got ''",
    ):
        assert expected in msg, (expected, msg)
    assert msg.count(str(tmp_path / "robot.yaml")) == 1 and "\n" not in msg


def test_duplicate_joint_names_are_named(tmp_path):
    data = _robot_dict()
    data["joints"][5]["name"] = "joint_1"
    with pytest.raises(ConfigError, match=r"joint names are not unique \(joint_1\)"):
        load_robot(_write(tmp_path, data))


def test_a_valid_robot_with_integers_and_no_offset_or_base_loads(tmp_path):
    data = _robot_dict()
    for joint in data["joints"]:
        joint.pop("offset")
    data["joints"][0]["d"] = 0  # an int is a number
    del data["base"]
    robot = load_robot(_write(tmp_path, data))
    assert robot.joints[0].d == 0.0 and robot.joints[0].offset == 0.0
    assert (robot.base2world == np.eye(4)).all()


def test_robot_file_that_is_not_yaml_gives_one_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("joints: [unclosed", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad.yaml: robot file is not valid YAML"):
        load_robot(p)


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
