"""The ``qa:`` parameters: the thresholds behind the report's verdict, and the checks that use them.

Each check returns :class:`Reason` records, which name what was measured, the threshold it broke (with its
params key) and the report section to look at, so the verdict reads "accepted share 62.4 % < 70 %
(qa.min_accepted_share): see Status counts" rather than a bare NEEDS ATTENTION.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any


def _check_fraction(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"qa.{name} must be a number from 0 to 1, got {value!r}")


def _check_positive(name: str, value: Any, allow_zero: bool = False) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(float(value))
    if not ok or float(value) < 0.0 or (not allow_zero and float(value) == 0.0):
        raise ValueError(f"qa.{name} must be a number {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def _check_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"qa.{name} must be an integer >= 0, got {value!r}")


@dataclass(frozen=True)
class QaParams:
    """params.yaml ``qa:``: when the report's verdict says NEEDS ATTENTION (defaults written once, here)."""

    min_accepted_share: float = 0.7  # accepted / all frames below this
    gate_margin_m: float = 0.005  # "just above the gate": allow_rmse < RMSE <= allow_rmse + this
    max_near_gate_share: float = 0.1  # share of gated frames just above the gate, above this
    min_split_trajectories: int = 3  # per split (train, val, test), fewer than this
    min_split_frames: int = 50  # per split, fewer accepted frames than this
    offset_min_m: float = 0.005  # camera-minus-FK mean on an axis at least this large ...
    offset_min_ratio: float = 2.0  # ... and at least this many standard deviations: "systematic offset: calibrate"
    constant_joint_std_rad: float = 1e-3  # a joint whose std over accepted frames is below this never moved
    max_failed_recordings: int = 0  # more failed recordings than this
    allow_camera_from_params: bool = False  # camera pose from params' world_to_camera_link instead of /tf_static

    def __post_init__(self) -> None:
        for name in ("min_accepted_share", "max_near_gate_share"):
            _check_fraction(name, getattr(self, name))
        for name in ("gate_margin_m", "offset_min_m", "constant_joint_std_rad"):
            _check_positive(name, getattr(self, name))
        _check_positive("offset_min_ratio", self.offset_min_ratio, allow_zero=True)
        for name in ("min_split_trajectories", "min_split_frames", "max_failed_recordings"):
            _check_count(name, getattr(self, name))
        if not isinstance(self.allow_camera_from_params, bool):
            value = self.allow_camera_from_params
            raise ValueError(f"qa.allow_camera_from_params must be true or false, got {value!r}")

    @classmethod
    def from_mapping(cls, section: Any) -> QaParams:
        """From a params ``qa:`` mapping (None: defaults); unknown keys are a ValueError."""
        if section is None:
            return cls()
        if not isinstance(section, dict):
            raise ValueError(f"qa must be a mapping, got {type(section).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(section) - known)
        if unknown:
            raise ValueError(f"unknown qa parameter(s): {', '.join(unknown)}")
        return cls(**section)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Reason:
    """One reason the dataset needs attention: what was found, the figure against its threshold, where to look."""

    message: str
    figure: str = ""  # the measured figure, e.g. "62.4 %"
    threshold: str = ""  # e.g. ">= 70 % (qa.min_accepted_share)"
    section: str = ""  # a report section id
    advice: str = ""  # what to do, e.g. "calibrate"


__all__ = ["QaParams", "Reason"]
