"""Run parameters: params.yaml as one frozen, typed config, built and validated in one pass.

Every section is a frozen dataclass whose field defaults are the only place defaults are written
(params.yaml repeats them for users; a test checks the two agree). Loading checks every value at once
(types, finiteness, ranges, choices, unknown keys) and raises one :class:`ConfigError` listing every
problem, so a bad value stops a run before any recording is opened. Each stage is handed only its own
section (``params.sync``, ``params.gate``, ...).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from pipeline.errors import ConfigError, PipelineError
from pipeline.vision.depth import DepthParams
from pipeline.vision.detect import DetectParams
from pipeline.yamlfile import read_yaml

T = TypeVar("T")

# Topic roles every recording must carry; the others are optional.
REQUIRED_TOPIC_ROLES = ("joint_states", "color", "depth", "camera_info")


def spec(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    above: float | None = None,
    choices: tuple[Any, ...] | None = None,
    nonempty: bool = False,
) -> Any:
    """A section field with its checks: ``lo <= v <= hi``, ``v > above``, ``v in choices``."""
    meta = {
        "lo": lo,
        "hi": hi,
        "above": above,
        "choices": choices,
        "nonempty": nonempty,
    }
    if isinstance(default, list | dict):
        raise TypeError("section defaults must be immutable (use a tuple)")
    return field(default=default, metadata={"check": meta})


# --- sections -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """A frame's pose in its parent: translation (m) and roll, pitch, yaw (rad), R = Rz(y) Ry(p) Rx(r)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TopicsParams:
    joint_states: str = spec("/left_arm/joint_states", nonempty=True)
    color: str = spec("/camera/color/image_raw", nonempty=True)
    depth: str = spec("/camera/aligned_depth_to_color/image_raw", nonempty=True)
    camera_info: str = spec("/camera/color/camera_info", nonempty=True)
    deprojected: str = "/camera/deprojection_position"  # "" when not recorded
    tf_static: str = "/tf_static"

    def get(self, role: str, default: str | None = None) -> str | None:
        return getattr(self, role, default) or default

    def roles(self) -> dict[str, str]:
        """Role -> topic name, for the roles that name a topic."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name)}


@dataclass(frozen=True)
class CameraParams:
    # used only when the recording has no /tf_static (or camera.source: params)
    world_to_camera_link: Pose = Pose(xyz=(0.0, 0.018, 0.435), rpy=(0.0, 0.0, 0.0))
    world_frame: str = spec("world", nonempty=True)
    optical_frame: str = spec("camera_color_optical_frame", nonempty=True)
    source: str = spec("tf_static", choices=("tf_static", "params", "calibrated"))


@dataclass(frozen=True)
class SyncParams:
    max_joint_gap_s: float = spec(0.1, above=0.0)
    depth_tolerance_s: float = spec(0.005, lo=0.0)
    pairing_window_s: float = spec(1.0, above=0.0)
    method: str = spec("local_quadratic", choices=("linear", "local_quadratic"))
    # header stamp = sense time + offset: joints are taken at stamp - offset ("calibrated": from calibration)
    camera_time_offset_s: float | str = spec(0.0, lo=-1.0, hi=1.0, choices=("calibrated",))


@dataclass(frozen=True)
class GateParams:
    allow_rmse: float = spec(0.025, above=0.0)  # metres; RMSE = sqrt((dx^2 + dy^2 + dz^2) / 3)
    x_range: float = 1.0  # metres; camera-derived world x above this is out of range
    model: str = spec("nominal", choices=("nominal", "calibrated"))


@dataclass(frozen=True)
class SplitFractions:
    train: float = spec(0.8, lo=0.0, hi=1.0)
    val: float = spec(0.1, lo=0.0, hi=1.0)
    test: float = spec(0.1, lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        if abs(self.train + self.val + self.test - 1.0) > 1e-6:
            raise ValueError("split.fractions must sum to 1")

    def as_dict(self) -> dict[str, float]:
        return {"train": self.train, "val": self.val, "test": self.test}


@dataclass(frozen=True)
class SplitParams:
    fractions: SplitFractions = SplitFractions()
    seed: int = 42
    dwell_velocity_rad_s: float = spec(0.05, above=0.0)
    min_trajectory_frames: int = spec(3, lo=1)
    gap_s: float = spec(0.5, above=0.0)
    velocity_window_frames: int = spec(2, lo=1)
    stratify: bool = True
    stratify_voxel_m: float = spec(0.1, above=0.0)
    balance_on: str = spec("accepted", choices=("accepted", "all"))


@dataclass(frozen=True)
class SeedRecipe:
    epochs: int = spec(50, lo=1)
    batch_size: int = spec(32, lo=1)
    learning_rate: float = spec(0.001, above=0.0)


@dataclass(frozen=True)
class TrainParams:
    label_source: str = spec("fk", choices=("fk", "camera", "calibrated"))
    architecture: str = spec("default", choices=("default", "seed"))
    hidden: tuple[int, ...] = spec((256, 256, 256, 256), lo=1, nonempty=True)
    ik_hidden: tuple[int, ...] = spec((256, 256, 256, 256), lo=1, nonempty=True)
    activation: str = spec("silu", choices=("relu", "silu", "gelu", "tanh"))
    epochs: int = spec(200, lo=1)
    ik_epochs: int = spec(150, lo=1)
    batch_size: int = spec(256, lo=1)
    learning_rate: float = spec(0.003, above=0.0)
    weight_decay: float = spec(0.0001, lo=0.0)
    patience: int = spec(30, lo=1)
    seed: int = 42
    synth_samples: int = spec(20000, lo=0)
    synth_joint_noise_rad: float = spec(0.0, lo=0.0)
    feature_floor: float = spec(0.1, above=0.0)
    position_floor_m: float = spec(0.01, above=0.0)
    ik_rotation_weight: float = spec(0.3, lo=0.0)
    ik_limit_weight: float = spec(10.0, lo=0.0)
    threads: int = spec(1, lo=1)
    seed_recipe: SeedRecipe = SeedRecipe()
    ik_refine_steps: int = spec(16, lo=0)  # damped least-squares steps on the analytic FK inside ik.onnx (0: off)
    ik_refine_seeds: int = spec(
        16, lo=0
    )  # fixed joint-box starts refined beside the net's guess (pipeline.learning.ik_refine)
    ik_refine_damping: float = spec(0.001, above=0.0)
    calibrated_robot: str = ""  # label_source calibrated: a calibration's robot.yaml or folder ("": the run's)


@dataclass(frozen=True)
class QaParams:
    """``qa:``: when the QA report's verdict says NEEDS ATTENTION (pipeline/report/qa.py uses them)."""

    min_accepted_share: float = spec(0.7, lo=0.0, hi=1.0)  # accepted / all frames below this
    gate_margin_m: float = spec(0.005, above=0.0)  # "just above the gate": allow_rmse < RMSE <= allow_rmse + this
    max_near_gate_share: float = spec(0.1, lo=0.0, hi=1.0)  # share of gated frames just above the gate
    min_split_trajectories: int = spec(3, lo=0)  # per split (train, val, test), fewer than this
    min_split_frames: int = spec(50, lo=0)  # per split, fewer accepted frames than this
    offset_min_m: float = spec(0.005, above=0.0)  # camera-minus-FK mean on an axis at least this large ...
    offset_min_ratio: float = spec(2.0, lo=0.0)  # ... and this many standard deviations: "systematic offset"
    constant_joint_std_rad: float = spec(1e-3, above=0.0)  # a joint whose std over accepted frames is below this
    max_failed_recordings: int = spec(0, lo=0)  # more failed recordings than this
    allow_camera_from_params: bool = False  # camera pose from params' world_to_camera_link instead of /tf_static

    def __post_init__(self) -> None:
        _check_instance(self, "qa")  # built directly (the report's tests, other code) as from params.yaml

    @classmethod
    def from_mapping(cls, section: Any) -> QaParams:
        """From a bare ``qa:`` mapping (None: defaults), checked like params.yaml."""
        return cls() if section is None else section_dataclass(cls, section, "qa")

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


LOSSES = (
    "linear",
    "soft_l1",
    "huber",
    "cauchy",
    "arctan",
)  # scipy.optimize.least_squares losses
FIT_GROUPS = ("camera", "time_offset", "joint_offset", "a", "alpha", "d", "tool")


@dataclass(frozen=True)
class CalibrateParams:
    """``calibrate:`` (pipeline/calibration/fit.py uses it). Defaults keep the behaviour without calibration
    (disabled)."""

    enabled: bool = False
    loss: str = "cauchy"  # scipy.optimize.least_squares robust loss (cauchy: far outliers weigh ~nothing)
    f_scale_m: float = 0.002  # residual (m) beyond which the loss turns robust
    fit: tuple[str, ...] = FIT_GROUPS  # which parameter groups to estimate
    max_time_offset_s: float = 0.1  # |camera time offset| bound (the scan's range)
    time_offset_step_s: float = 0.001  # the residual-vs-offset scan's step
    min_moving_frames: int = 30  # fewer frames with the LED moving >= 2 cm/s: the offset stays fixed
    holdout_fraction: float = 0.2  # share of trajectories held out for validation
    seed: int = 42
    prior_length_m: float = 0.01  # prior std of a, d and the tool about nominal
    prior_angle_rad: float = 0.02  # prior std of zero offsets and twists about nominal
    max_joint_gap_s: float = 0.1  # frames whose joints span a larger gap are not used
    max_frames: int = 50000  # more usable frames than this: an even subsample is fitted
    max_nfev: int = 100

    def __post_init__(self) -> None:
        problems: list[str] = []
        if self.loss not in LOSSES:
            problems.append(f"calibrate.loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        unknown = [g for g in self.fit if g not in FIT_GROUPS]
        if unknown:
            problems.append(f"calibrate.fit has unknown groups {unknown} (known: {', '.join(FIT_GROUPS)})")
        positive = (
            "f_scale_m",
            "time_offset_step_s",
            "prior_length_m",
            "prior_angle_rad",
            "max_joint_gap_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                problems.append(f"calibrate.{name} must be a number > 0")
        if not (math.isfinite(self.max_time_offset_s) and self.max_time_offset_s >= 0):
            problems.append("calibrate.max_time_offset_s must be >= 0")
        if not 0.0 <= self.holdout_fraction < 1.0:
            problems.append("calibrate.holdout_fraction must be in [0, 1)")
        for name in ("min_moving_frames", "max_frames", "max_nfev"):
            if int(getattr(self, name)) < 1:
                problems.append(f"calibrate.{name} must be >= 1")
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any] | None, source: str | None = None) -> CalibrateParams:
        """From a params section (unknown keys and bad values raise one ConfigError)."""
        raw = dict(raw or {})
        unknown = sorted(set(raw) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(f"invalid params: unknown calibrate keys {unknown}", path=source)
        if "fit" in raw:
            fit = raw["fit"]
            raw["fit"] = (fit,) if isinstance(fit, str) else tuple(fit)
        try:
            return cls(**raw)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"invalid params: {err}", path=source) from err


# --- the config -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Params:
    """Validated parameters of a run. Sections are typed; ``base_dir`` resolves relative paths."""

    robot: str = spec("robots/hex7bot_left.yaml", nonempty=True)  # relative to the params file
    recordings: str = spec("recordings", nonempty=True)  # what the DVC pipeline processes
    topics: TopicsParams = TopicsParams()
    camera: CameraParams = CameraParams()
    sync: SyncParams = SyncParams()
    detect: DetectParams = DetectParams()  # noqa: RUF009 (frozen)
    depth: DepthParams = DepthParams()  # noqa: RUF009 (frozen)
    gate: GateParams = GateParams()
    split: SplitParams = SplitParams()
    train: TrainParams = TrainParams()
    qa: QaParams = field(default_factory=QaParams)
    calibrate: CalibrateParams = CalibrateParams()
    base_dir: Path = field(default=Path("."), metadata={"internal": True})
    source: str | None = field(default=None, metadata={"internal": True})

    @property
    def raw(self) -> dict[str, Any]:
        """The parameters as plain YAML-like data (what summary.json records)."""
        return {f.name: plain(getattr(self, f.name)) for f in fields(self) if not f.metadata.get("internal")}

    def section(self, name: str) -> dict[str, Any]:
        """One section as plain data (for code that reads mappings)."""
        value = plain(getattr(self, name))
        return value if isinstance(value, dict) else {}

    @property
    def robot_path(self) -> Path:
        """The robot file: relative to the params file, else the bundled robot it names (a wheel install)."""
        from pipeline.resources import resolve_robot_path

        return resolve_robot_path(self.robot, self.base_dir)

    @property
    def recordings_path(self) -> Path:
        path = Path(self.recordings)
        return path if path.is_absolute() else self.base_dir / path

    def load_robot(
        self,
    ):  # -> Robot (import kept local: robot imports nothing from here)
        from pipeline.geometry.robot import load_robot

        return load_robot(self.robot_path)

    def replace(self, **sections: Any) -> Params:
        return dataclasses.replace(self, **sections)


def plain(value: Any) -> Any:
    """Dataclasses -> dicts, tuples -> lists, recursively (YAML/JSON-ready)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in fields(value) if not f.metadata.get("internal")}
    if isinstance(value, tuple | list):
        return [plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def defaults() -> dict[str, Any]:
    """The default parameters as plain data (what params.yaml must say)."""
    return Params().raw


# --- building and checking ------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _Builder:
    """Builds section dataclasses from mappings, gathering every problem instead of stopping at the first."""

    def __init__(self) -> None:
        self.problems: list[str] = []

    def build(self, cls: type[T], data: Any, prefix: str) -> T | None:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            self.problems.append(f"{prefix} must be a mapping, got {_describe(data)}")
            return None
        known = [f for f in fields(cls) if f.init and not f.metadata.get("internal")]
        names = {f.name for f in known}
        for key in data:
            if key not in names:
                self.problems.append(f"unknown key {prefix}.{key} (known: {', '.join(sorted(names))})")
        hints = typing.get_type_hints(cls)
        values: dict[str, Any] = {}
        ok = True
        for f in known:
            if f.name not in data:
                continue
            value = self.value(
                hints[f.name],
                data[f.name],
                f"{prefix}.{f.name}",
                f.metadata.get("check"),
            )
            if value is _BAD:
                ok = False
            else:
                values[f.name] = value
        if not ok:
            return None
        try:
            return cls(**values)
        except (ValueError, TypeError, PipelineError) as err:
            message = err.problem if isinstance(err, PipelineError) else str(err)
            self.problems.append(message if prefix.split(".")[0] in message else f"{prefix}: {message}")
            return None

    def value(self, hint: Any, value: Any, name: str, check: Mapping[str, Any] | None) -> Any:
        origin = typing.get_origin(hint)
        if dataclasses.is_dataclass(hint):
            built = self.build(hint, value, name)
            return _BAD if built is None else built
        if origin in (typing.Union, types.UnionType):
            options = [a for a in typing.get_args(hint) if a is not type(None)]
            if value is None and type(None) in typing.get_args(hint):
                return None
            if str in options and isinstance(value, str):
                return self.scalar(str, value, name, check, choices_only=True)
            number = next((o for o in options if o in (int, float)), None)
            if number is not None and _is_number(value):
                return self.scalar(number, value, name, check, choices_only=False)
            choices = (check or {}).get("choices")
            extra = f" or one of {', '.join(map(str, choices))}" if choices else ""
            self.problems.append(f"{name} must be a number{extra}, got {_describe(value)}")
            return _BAD
        if origin is tuple:
            args = typing.get_args(hint)
            if not isinstance(value, list | tuple):
                self.problems.append(f"{name} must be a list, got {_describe(value)}")
                return _BAD
            if len(args) == 2 and args[1] is Ellipsis:
                item_types = [args[0]] * len(value)
                if (check or {}).get("nonempty") and not value:
                    self.problems.append(f"{name} must not be empty")
                    return _BAD
            else:
                item_types = list(args)
                if len(value) != len(args):
                    self.problems.append(f"{name} must have {len(args)} entries, got {len(value)}")
                    return _BAD
            items = [
                self.scalar(t, v, f"{name}[{i}]", check) for i, (t, v) in enumerate(zip(item_types, value, strict=True))
            ]
            return _BAD if any(i is _BAD for i in items) else tuple(items)
        if hint is Any:
            return value
        return self.scalar(hint, value, name, check)

    def scalar(
        self,
        kind: Any,
        value: Any,
        name: str,
        check: Mapping[str, Any] | None,
        choices_only: bool = False,
    ) -> Any:
        check = check or {}
        if kind is bool:
            if not isinstance(value, bool):
                self.problems.append(f"{name} must be true or false, got {_describe(value)}")
                return _BAD
            return value
        if kind is str:
            if not isinstance(value, str):
                self.problems.append(f"{name} must be a string, got {_describe(value)}")
                return _BAD
            if check.get("nonempty") and not value:
                self.problems.append(f"{name} must not be empty")
                return _BAD
            choices = check.get("choices")
            if choices and value not in choices:
                self.problems.append(f"{name} must be one of {', '.join(map(str, choices))}, got {_describe(value)}")
                return _BAD
            return value
        if kind is int:
            if not isinstance(value, int) or isinstance(value, bool):
                self.problems.append(f"{name} must be an integer, got {_describe(value)}")
                return _BAD
        elif kind is float:
            if not _is_number(value):
                self.problems.append(f"{name} must be a number, got {_describe(value)}")
                return _BAD
            if not math.isfinite(value):
                self.problems.append(f"{name} must be finite, got {value}")
                return _BAD
            value = float(value)
        else:
            return value
        lo, hi, above = check.get("lo"), check.get("hi"), check.get("above")
        if lo is not None and value < lo:
            self.problems.append(f"{name} must be >= {lo}, got {value}")
            return _BAD
        if hi is not None and value > hi:
            self.problems.append(f"{name} must be <= {hi}, got {value}")
            return _BAD
        if above is not None and not value > above:
            self.problems.append(f"{name} must be > {above}, got {value}")
            return _BAD
        return value


_BAD = object()


def _check_instance(obj: Any, prefix: str) -> None:
    """The field checks of params.yaml for an instance built directly: ValueError listing every problem."""
    builder = _Builder()
    hints = typing.get_type_hints(type(obj))
    for f in fields(obj):
        if not f.metadata.get("internal"):
            builder.value(hints[f.name], getattr(obj, f.name), f"{prefix}.{f.name}", f.metadata.get("check"))
    if builder.problems:
        raise ValueError("; ".join(builder.problems))


def params_from_dict(data: Any, base_dir: str | Path = ".", source: str | None = None) -> Params:
    """Build and check the whole config; every problem in one :class:`ConfigError`."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError("params must be a mapping", path=source)
    builder = _Builder()
    sections: dict[str, Any] = {}
    top = {f.name: f for f in fields(Params) if not f.metadata.get("internal")}
    for key in data:
        if key not in top:
            builder.problems.append(f"unknown section {key!r} (known: {', '.join(sorted(top))})")
    hints = typing.get_type_hints(Params)
    for name, f in top.items():
        if name not in data:
            continue
        value = builder.value(hints[name], data[name], name, f.metadata.get("check"))
        if value is not _BAD:
            sections[name] = value
    if builder.problems:
        raise ConfigError("invalid params: " + "; ".join(builder.problems), path=source)
    return Params(**sections, base_dir=Path(base_dir), source=source)


def load_params(path: str | Path | None) -> Params:
    """Load a params file (None: built-in defaults relative to the working directory)."""
    if path is None:
        return params_from_dict({}, base_dir=Path.cwd())
    path = Path(path)
    data = read_yaml(path, "params")
    return params_from_dict(data, base_dir=path.resolve().parent, source=str(path))


def section_dataclass(cls: type[T], section: Mapping[str, Any], name: str) -> T:
    """A frozen section dataclass from one mapping, checked like params.yaml (for code and tests that hold
    a bare mapping)."""
    builder = _Builder()
    built = builder.build(cls, section, name)
    if builder.problems or built is None:
        raise ConfigError("invalid params: " + "; ".join(builder.problems))
    return built


# --- what the calibration switches ask for (here, so the stages before calibrate do not import it) -----------


def wants_calibration(params: Params) -> bool:
    """Whether a run must calibrate: asked for, or a stage is told to use the calibration."""
    enabled = bool(getattr(params.calibrate, "enabled", False)) if params.calibrate is not None else False
    return (
        enabled
        or params.camera.source == "calibrated"
        or params.sync.camera_time_offset_s == "calibrated"
        or params.gate.model == "calibrated"
    )


def first_pass_params(params: Params) -> Params:
    """What the per-recording pass runs with before a calibration exists: the measured references."""
    camera, sync, gate = params.camera, params.sync, params.gate
    if camera.source == "calibrated":
        camera = dataclasses.replace(camera, source="tf_static")
    if sync.camera_time_offset_s == "calibrated":
        sync = dataclasses.replace(sync, camera_time_offset_s=0.0)
    if gate.model == "calibrated":
        gate = dataclasses.replace(gate, model="nominal")
    return params.replace(camera=camera, sync=sync, gate=gate)
