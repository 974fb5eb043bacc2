"""Run parameters: params.yaml (CONTRACT keys plus armpipe's own), loaded with defaults and validated."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from pipeline.errors import ConfigError
from pipeline.yamlfile import read_yaml

T = TypeVar("T")

DEFAULT_TOPICS: dict[str, str] = {
    "joint_states": "/left_arm/joint_states",
    "color": "/camera/color/image_raw",
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "camera_info": "/camera/color/camera_info",
    "deprojected": "/camera/deprojection_position",
    "tf_static": "/tf_static",
}

DEFAULTS: dict[str, Any] = {
    "robot": "robots/hex7bot_left.yaml",
    "recordings": "recordings",
    "topics": DEFAULT_TOPICS,
    "camera": {
        "world_to_camera_link": {"xyz": [0.0, 0.018, 0.435], "rpy": [0.0, 0.0, 0.0]},
        "world_frame": "world",
        "optical_frame": "camera_color_optical_frame",
    },
    "sync": {"max_joint_gap_s": 0.1, "depth_tolerance_s": 0.005, "pairing_window_s": 1.0},
    "detect": {
        "core_min_value": 200,
        "core_max_saturation": 110,
        "halo_min_red_ratio": 1.35,
        "min_confidence": 0.5,
        "window_px": 7,
    },
    "depth": {"window_px": 3, "min_valid_fraction": 0.3, "min_m": 0.1, "max_m": 3.0},
    "gate": {"allow_rmse": 0.025, "x_range": 1.0},
    "split": {
        "fractions": {"train": 0.8, "val": 0.1, "test": 0.1},
        "seed": 42,
        "dwell_velocity_rad_s": 0.05,
        "min_trajectory_frames": 3,
        "gap_s": 0.5,
        "velocity_window_frames": 2,
        "stratify": True,
        "stratify_voxel_m": 0.1,
        "balance_on": "accepted",
    },
    "train": {
        "label_source": "fk",
        "architecture": "default",
        "hidden": [256, 256, 256, 256],
        "ik_hidden": [256, 256, 256, 256],
        "activation": "silu",
        "epochs": 200,
        "ik_epochs": 150,
        "batch_size": 256,
        "learning_rate": 0.003,
        "weight_decay": 0.0001,
        "patience": 30,
        "seed": 42,
        "synth_samples": 20000,
        "synth_joint_noise_rad": 0.0,
        "feature_floor": 0.1,
        "position_floor_m": 0.01,
        "ik_rotation_weight": 0.3,
        "ik_limit_weight": 10.0,
        "threads": 1,
        "seed_recipe": {"epochs": 50, "batch_size": 32, "learning_rate": 0.001},
    },
}

# Topic roles every recording must carry; the others are optional.
REQUIRED_TOPIC_ROLES = ("joint_states", "color", "depth", "camera_info")


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


@dataclass(frozen=True)
class Params:
    """Validated parameters. ``raw`` is the merged mapping; sections are read through properties."""

    raw: dict[str, Any]
    base_dir: Path = field(default=Path("."))
    source: str | None = None

    def section(self, name: str) -> dict[str, Any]:
        return self.raw[name]

    @property
    def topics(self) -> dict[str, str]:
        return self.raw["topics"]

    @property
    def robot_path(self) -> Path:
        path = Path(self.raw["robot"])
        return path if path.is_absolute() else self.base_dir / path

    @property
    def recordings_path(self) -> Path:
        path = Path(self.raw["recordings"])
        return path if path.is_absolute() else self.base_dir / path

    def load_robot(self):  # -> Robot (import kept local: robot imports nothing from here)
        from pipeline.robot import load_robot

        return load_robot(self.robot_path)


def params_from_dict(data: Any, base_dir: str | Path = ".", source: str | None = None) -> Params:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("params must be a mapping", path=source)
    merged = _merge(DEFAULTS, data)
    _validate(merged, source)
    return Params(raw=merged, base_dir=Path(base_dir), source=source)


def _validate(p: dict[str, Any], source: str | None) -> None:
    problems: list[str] = []

    def number(section: str, key: str, positive: bool = True) -> None:
        value = p.get(section, {}).get(key)
        if not isinstance(value, int | float) or isinstance(value, bool):
            problems.append(f"{section}.{key} must be a number")
        elif positive and value <= 0:
            problems.append(f"{section}.{key} must be > 0")

    for role in REQUIRED_TOPIC_ROLES:
        if not isinstance(p["topics"].get(role), str) or not p["topics"][role]:
            problems.append(f"topics.{role} must be a topic name")
    number("sync", "max_joint_gap_s")
    number("sync", "depth_tolerance_s", positive=False)
    number("gate", "allow_rmse")
    number("gate", "x_range", positive=False)
    fractions = p["split"].get("fractions", {})
    if set(fractions) != {"train", "val", "test"}:
        problems.append("split.fractions must have exactly train, val and test")
    else:
        vals = list(fractions.values())
        if any(not isinstance(v, int | float) or v < 0 for v in vals) or abs(sum(vals) - 1.0) > 1e-6:
            problems.append("split.fractions must be non-negative and sum to 1")
    if not isinstance(p["split"].get("seed"), int):
        problems.append("split.seed must be an integer")
    w2c = p["camera"].get("world_to_camera_link", {})
    if not (isinstance(w2c, dict) and len(w2c.get("xyz", [])) == 3 and len(w2c.get("rpy", [])) == 3):
        problems.append("camera.world_to_camera_link must have xyz: [x, y, z] and rpy: [r, p, y]")
    window = p["depth"].get("window_px")
    if not isinstance(window, int) or not 1 <= window <= 8:
        problems.append("depth.window_px must be an integer from 1 to 8 (ingest keeps a 17x17 window)")
    if p["train"].get("label_source") not in ("fk", "camera"):
        problems.append("train.label_source must be fk or camera")
    if p["train"].get("architecture") not in ("default", "seed"):
        problems.append("train.architecture must be default or seed")
    if problems:
        raise ConfigError("invalid params: " + "; ".join(problems), path=source)


def section_dataclass(cls: type[T], section: Mapping[str, Any], name: str) -> T:
    """A frozen parameter dataclass from one params.yaml section: unknown keys are an error, missing ones
    take the dataclass defaults, and the dataclass's own checks (``__post_init__``) apply."""
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(section) - known)
    if unknown:
        raise ConfigError(f"unknown {name} parameter(s): {', '.join(unknown)}")
    try:
        return cls(**{key: section[key] for key in known if key in section})
    except TypeError as err:
        raise ConfigError(f"invalid {name} parameters ({err})") from err


def load_params(path: str | Path | None) -> Params:
    """Load a params file (None: built-in defaults relative to the working directory)."""
    if path is None:
        return params_from_dict({}, base_dir=Path.cwd())
    path = Path(path)
    data = read_yaml(path, "params")
    return params_from_dict(data, base_dir=path.resolve().parent, source=str(path))
