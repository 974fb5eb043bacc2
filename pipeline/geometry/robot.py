"""Robot descriptions (modified DH YAML, see CONTRACT.md), validated on load."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import ConfigError
from pipeline.geometry.transforms import FloatArray, transform_from_xyz_rpy
from pipeline.yamlfile import read_yaml

N_JOINTS = 6
SUPPORTED_CONVENTIONS = ("modified",)
_JOINT_KEYS = ("name", "a", "alpha", "d", "offset", "lower", "upper")
log = logging.getLogger(__name__)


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
    model: str | None = None  # the robot model (e.g. hex7bot), where ``name`` is this arm's name (left_arm)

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
        from pipeline.geometry.transforms import rpy_from_matrix

        def pose(t: FloatArray) -> dict[str, list[float]]:
            return {
                "xyz": [float(v) for v in t[:3, 3]],
                "rpy": [float(v) for v in rpy_from_matrix(t[:3, :3])],
            }

        return {
            "name": self.name,
            **({"model": self.model} if self.model else {}),
            "dh_convention": "modified",
            "joints": [{k: getattr(j, k) for k in _JOINT_KEYS} for j in self.joints],
            "tool": pose(self.tool2flange),
            "base": pose(self.base2world),
        }


def robot_from_dict(data: Any, source: str | Path | None = None) -> Robot:
    """Build and validate a Robot; all problems are gathered and raised together as one ConfigError.

    Every key must be known, every number a finite int or float (a string, a bool, NaN or infinity is an error),
    every name a non-empty string, and each pose ``{xyz: [x, y, z], rpy: [r, p, y]}``.
    """
    where = str(source) if source is not None else None
    problems: list[str] = []
    if not isinstance(data, dict):
        raise ConfigError("robot description must be a mapping", path=where)
    _unknown_keys(data, _TOP_KEYS, "", problems)
    name = data.get("name")
    if name is None:
        problems.append("missing key 'name'")
    elif not isinstance(name, str) or not name.strip():
        problems.append(f"name must be a non-empty string, got {_show(name)}")
    model = data.get("model")
    if model is not None and (not isinstance(model, str) or not model.strip()):
        problems.append(f"model must be a non-empty string, got {_show(model)}")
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
            spec = _joint_or_problems(i, raw, problems)
            if spec is not None:
                joints.append(spec)
        names = [j.name for j in joints]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            problems.append(f"joint names are not unique ({', '.join(duplicated)})")
    tool = _pose_or_problem(data, "tool", problems)
    base = _pose_or_problem(data, "base", problems, default_identity=True)
    if problems:
        raise ConfigError("invalid robot description: " + "; ".join(problems), path=where)
    return Robot(
        name=str(name), joints=tuple(joints), tool2flange=tool, base2world=base, source=where, model=model or None
    )


_TOP_KEYS = ("name", "model", "dh_convention", "joints", "tool", "base")
_POSE_KEYS = ("xyz", "rpy")
_OPTIONAL_JOINT_KEYS = {"offset": 0.0}


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _unknown_keys(mapping: dict, known: tuple[str, ...], where: str, problems: list[str]) -> None:
    unknown = [str(k) for k in mapping if k not in known]
    if unknown:
        prefix = f"{where} has unknown" if where else "unknown"
        problems.append(f"{prefix} key(s) {', '.join(map(repr, unknown))} (known: {', '.join(known)})")


def _finite_number(value: Any, what: str, problems: list[str]) -> float | None:
    """``value`` as a float when it is a finite int or float; else a problem and None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        problems.append(f"{what} must be a number, got {_show(value)}")
        return None
    number = float(value)
    if not np.isfinite(number):
        problems.append(f"{what} must be finite, got {number}")
        return None
    return number


def _joint_or_problems(i: int, raw: Any, problems: list[str]) -> JointSpec | None:
    label = f"joint {i + 1}"
    if not isinstance(raw, dict):
        problems.append(f"{label} is not a mapping")
        return None
    missing = [k for k in _JOINT_KEYS if k not in raw and k not in _OPTIONAL_JOINT_KEYS]
    if missing:
        problems.append(f"{label} missing key(s) {', '.join(missing)}")
    _unknown_keys(raw, _JOINT_KEYS, label, problems)
    name = raw.get("name")
    if "name" in raw and (not isinstance(name, str) or not name.strip()):
        problems.append(f"{label} name must be a non-empty string, got {_show(name)}")
        name = None
    label = name if isinstance(name, str) and name.strip() else label
    values: dict[str, float] = {}
    ok = not missing and name is not None
    for key in _JOINT_KEYS[1:]:
        if key not in raw:
            values[key] = _OPTIONAL_JOINT_KEYS.get(key, 0.0)
            continue
        number = _finite_number(raw[key], f"{label}.{key}", problems)
        if number is None:
            ok = False
        else:
            values[key] = number
    if not ok:
        return None
    spec = JointSpec(name=str(name), **values)
    if spec.lower > spec.upper:
        problems.append(f"joint {spec.name} has lower {spec.lower} > upper {spec.upper}")
    return spec


def _pose_or_problem(data: dict, key: str, problems: list[str], default_identity: bool = False) -> FloatArray:
    raw = data.get(key)
    if raw is None:
        if not default_identity:
            problems.append(f"missing key '{key}' (xyz, rpy)")
        return np.eye(4)
    if not isinstance(raw, dict):
        problems.append(f"'{key}' must have xyz: [x, y, z] and rpy: [r, p, y], got {_show(raw)}")
        return np.eye(4)
    _unknown_keys(raw, _POSE_KEYS, f"'{key}'", problems)
    parts: dict[str, list[float]] = {}
    ok = True
    for part in _POSE_KEYS:
        value = raw.get(part, [0.0, 0.0, 0.0])
        if not isinstance(value, list | tuple) or len(value) != 3:
            problems.append(f"{key}.{part} must be a list of 3 numbers, got {_show(value)}")
            ok = False
            continue
        numbers = [_finite_number(v, f"{key}.{part}[{j}]", problems) for j, v in enumerate(value)]
        if any(n is None for n in numbers):
            ok = False
        else:
            parts[part] = [float(n) for n in numbers if n is not None]
    if not ok:
        return np.eye(4)
    return transform_from_xyz_rpy(parts["xyz"], parts["rpy"])


def load_robot(path: str | Path) -> Robot:
    """Load and validate a robot file. A path ``.../robots/<name>.yaml`` that does not exist but names a robot
    armpipe bundles (``robots/hex7bot_left.yaml`` from a params file outside the repository, or from the
    defaults) loads the bundled copy; Robot.source says which file was read."""
    p = Path(path)
    if not p.exists():
        from pipeline.resources import bundled_robot_for

        bundled = bundled_robot_for(p)
        if bundled is not None:
            log.info("%s does not exist: using armpipe's bundled %s", p, bundled)
            p = bundled
    return robot_from_dict(read_yaml(p, "robot file"), source=p)
