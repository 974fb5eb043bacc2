"""Robot descriptions (modified DH YAML, see CONTRACT.md), validated on load."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import ConfigError
from pipeline.geometry import FloatArray, transform_from_xyz_rpy
from pipeline.yamlfile import read_yaml

N_JOINTS = 6
SUPPORTED_CONVENTIONS = ("modified",)
_JOINT_KEYS = ("name", "a", "alpha", "d", "offset", "lower", "upper")


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint in modified (Craig) DH: RotX(alpha) TransX(a) RotZ(q + offset) TransZ(d)."""

    name: str
    a: float
    alpha: float
    d: float
    offset: float
    lower: float
    upper: float


@dataclass(frozen=True)
class Robot:
    """A six-joint arm: DH chain plus the tool (LED) and the base's pose in the world."""

    name: str
    joints: tuple[JointSpec, ...]
    tool2flange: FloatArray = field(repr=False)
    base2world: FloatArray = field(repr=False)
    source: str | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def lower(self) -> FloatArray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> FloatArray:
        return np.array([j.upper for j in self.joints])

    def dh_table(self) -> FloatArray:
        """[6, 4] array of (a, alpha, d, offset) per joint."""
        return np.array([[j.a, j.alpha, j.d, j.offset] for j in self.joints], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        from pipeline.geometry import rpy_from_matrix

        def pose(t: FloatArray) -> dict[str, list[float]]:
            return {
                "xyz": [float(v) for v in t[:3, 3]],
                "rpy": [float(v) for v in rpy_from_matrix(t[:3, :3])],
            }

        return {
            "name": self.name,
            "dh_convention": "modified",
            "joints": [{k: getattr(j, k) for k in _JOINT_KEYS} for j in self.joints],
            "tool": pose(self.tool2flange),
            "base": pose(self.base2world),
        }


def robot_from_dict(data: Any, source: str | Path | None = None) -> Robot:
    """Build and validate a Robot; all problems are gathered and raised together as one ConfigError."""
    where = str(source) if source is not None else None
    problems: list[str] = []
    if not isinstance(data, dict):
        raise ConfigError("robot description must be a mapping", path=where)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        problems.append("missing key 'name'")
    convention = data.get("dh_convention")
    if convention is None:
        problems.append("missing key 'dh_convention'")
    elif convention not in SUPPORTED_CONVENTIONS:
        problems.append(f"unknown dh_convention {convention!r} (supported: {', '.join(SUPPORTED_CONVENTIONS)})")
    raw_joints = data.get("joints")
    joints: list[JointSpec] = []
    if not isinstance(raw_joints, list):
        problems.append("missing key 'joints' (a list of six joints)")
    else:
        if len(raw_joints) != N_JOINTS:
            problems.append(f"expected {N_JOINTS} joints, found {len(raw_joints)}")
        for i, raw in enumerate(raw_joints):
            if not isinstance(raw, dict):
                problems.append(f"joint {i + 1} is not a mapping")
                continue
            missing = [k for k in _JOINT_KEYS if k not in raw and k != "offset"]
            if missing:
                problems.append(f"joint {i + 1} missing key(s) {', '.join(missing)}")
                continue
            try:
                spec = JointSpec(
                    name=str(raw["name"]),
                    **{k: float(raw.get(k, 0.0)) for k in _JOINT_KEYS if k != "name"},
                )
            except (TypeError, ValueError):
                problems.append(f"joint {i + 1} has a non-numeric value")
                continue
            if not all(np.isfinite([spec.a, spec.alpha, spec.d, spec.offset, spec.lower, spec.upper])):
                problems.append(f"joint {spec.name} has a non-finite value")
            if spec.lower > spec.upper:
                problems.append(f"joint {spec.name} has lower {spec.lower} > upper {spec.upper}")
            joints.append(spec)
        names = [j.name for j in joints]
        if len(set(names)) != len(names):
            problems.append("joint names are not unique")
    tool = _pose_or_problem(data, "tool", problems)
    base = _pose_or_problem(data, "base", problems, default_identity=True)
    if problems:
        raise ConfigError("invalid robot description: " + "; ".join(problems), path=where)
    return Robot(name=str(name), joints=tuple(joints), tool2flange=tool, base2world=base, source=where)


def _pose_or_problem(data: dict, key: str, problems: list[str], default_identity: bool = False) -> FloatArray:
    raw = data.get(key)
    if raw is None:
        if default_identity:
            return np.eye(4)
        problems.append(f"missing key '{key}' (xyz, rpy)")
        return np.eye(4)
    try:
        return transform_from_xyz_rpy(raw.get("xyz", [0, 0, 0]), raw.get("rpy", [0, 0, 0]))
    except (AttributeError, TypeError, ValueError):
        problems.append(f"'{key}' must have xyz: [x, y, z] and rpy: [r, p, y]")
        return np.eye(4)


def load_robot(path: str | Path) -> Robot:
    return robot_from_dict(read_yaml(path, "robot"), source=path)
