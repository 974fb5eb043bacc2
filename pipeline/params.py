"""Run parameters: params.yaml as one frozen, typed config, built and checked in one pass.

Every section is a frozen dataclass here whose field defaults are the only place defaults are written
(params.yaml repeats them for users; a test checks the two agree) and whose :func:`spec` states each
field's checks. One checker (:func:`_problems`) runs when any section is constructed, from params.yaml
or in code, and raises one :class:`ConfigError` listing every problem (types, finiteness, ranges,
choices, the rules between fields); the reader adds unknown keys and non-mappings to the same line, so a
bad value stops a run before any recording is opened. Each stage is handed its own typed section
(``params.sync``, ``params.gate``, ...). This module imports no numerical or vision library.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from pipeline.errors import ConfigError
from pipeline.yamlfile import read_yaml, short

S = TypeVar("S", bound="Section")

# Topic roles every recording must carry; the others are optional.
REQUIRED_TOPIC_ROLES = ("joint_states", "color", "depth", "camera_info")
# Half-size of the depth window ingest keeps around the LED (pipeline.ingest.evidence): depth.window_px
# can be at most this.
KEPT_WINDOW_HALF_PX = 8


def spec(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    above: float | None = None,
    below: float | None = None,
    choices: tuple[Any, ...] | None = None,
    nonempty: bool = False,
) -> Any:
    """A section field with its checks: ``lo <= v <= hi``, ``above < v < below``, ``v in choices`` (for a
    list, of every entry)."""
    meta = {"lo": lo, "hi": hi, "above": above, "below": below, "choices": choices, "nonempty": nonempty}
    if isinstance(default, list | dict):
        raise TypeError("section defaults must be immutable (use a tuple)")
    return field(default=default, metadata={"check": meta})


class Section:
    """A checked section: constructing one runs the checker (ConfigError listing every problem).

    ``prefix`` (``class DetectParams(Section, prefix="detect")``) names the section in messages
    (``detect.window_px``); ``_rules`` states what holds between fields, checked once every field is valid
    on its own.
    """

    PREFIX = ""

    def __init_subclass__(cls, prefix: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.PREFIX = prefix

    def __post_init__(self) -> None:
        problems = _problems(self, self.PREFIX)
        if problems:
            raise ConfigError("; ".join(problems))

    def _rules(self, at: str) -> Iterator[str]:
        return iter(())

    @classmethod
    def from_mapping(cls: type[S], data: Any, source: str | None = None) -> S:
        """From one section's mapping as params.yaml holds it (None: the defaults); missing keys take
        defaults, unknown keys and bad values raise one ConfigError."""
        reader = _Reader()
        built = reader.section(cls, {} if data is None else data, cls.PREFIX)
        if reader.problems or built is _BAD:
            raise ConfigError("invalid params: " + "; ".join(reader.problems), path=source)
        return built


# --- reading and checking ---------------------------------------------------------------------------


_BAD = object()


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in fields(cls) if f.init and not f.metadata.get("internal")]


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _Reader:
    """YAML data -> section objects. It checks only the shape (mappings, unknown keys) and converts
    structurally (mappings -> their dataclass, lists -> tuples, ints -> floats where a float is declared);
    every value is checked by :func:`_problems` when its section is constructed. Problems are gathered,
    not raised, so one message lists them all."""

    def __init__(self) -> None:
        self.problems: list[str] = []

    def section(self, cls: type, data: Any, prefix: str, **internal: Any) -> Any:
        if not isinstance(data, Mapping):
            self.problems.append(f"{prefix or 'params'} must be a mapping, got {_describe(data)}")
            return _BAD
        known = {f.name: f for f in _fields(cls)}
        for key in data:
            if key not in known:
                what = f"section {_describe(key)}" if not prefix else f"key {prefix}.{short(key)}"
                self.problems.append(f"unknown {what} (known: {', '.join(sorted(known))})")
        hints = _hints(cls)
        values = {}
        for name in known:
            if name in data:
                value = self.value(hints[name], data[name], _join(prefix, name))
                if value is not _BAD:
                    values[name] = value
        try:
            return cls(**values, **internal)
        except ConfigError as err:
            self.problems.append(err.problem)
            return _BAD

    def value(self, hint: Any, value: Any, name: str) -> Any:
        if dataclasses.is_dataclass(hint):
            value = {} if value is None else value  # an empty section in YAML: its defaults
            if not isinstance(value, Mapping):
                self.problems.append(f"{name} must be a mapping, got {_describe(value)}")
                return _BAD
            return self.section(hint, value, name)
        if typing.get_origin(hint) in (typing.Union, types.UnionType):
            options = typing.get_args(hint)
            return float(value) if float in options and _is_number(value) else value
        if typing.get_origin(hint) is tuple:
            args = typing.get_args(hint)
            if not isinstance(value, list | tuple):
                return value
            if len(args) == 2 and args[1] is Ellipsis:
                args = (args[0],) * len(value)
            if len(args) != len(value):
                return tuple(value)
            return tuple(float(v) if t is float and _is_number(v) else v for t, v in zip(args, value, strict=True))
        return float(value) if hint is float and _is_number(value) else value


def _problems(obj: Any, prefix: str) -> list[str]:
    """What is wrong with a section's values: each field against its type and :func:`spec`, nested
    dataclasses field by field, then the section's rules (``_rules``) when its fields are sound."""
    out: list[str] = []
    hints = _hints(type(obj))
    for f in _fields(type(obj)):
        _check_value(hints[f.name], getattr(obj, f.name), _join(prefix, f.name), f.metadata.get("check") or {}, out)
    if not out:
        out.extend(obj._rules(prefix) if hasattr(obj, "_rules") else ())
    return out


def _check_value(hint: Any, value: Any, name: str, check: Mapping[str, Any], out: list[str]) -> None:
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, hint):
            out.append(f"{name} must be a mapping, got {_describe(value)}")
        elif not isinstance(value, Section):  # a Section was checked when it was constructed
            out.extend(_problems(value, name))
        return
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None and type(None) in typing.get_args(hint):
            return
        number = next((o for o in options if o in (int, float)), None)
        choices = check.get("choices")
        if str in options and isinstance(value, str) and (number is None or not choices or value in choices):
            _check_scalar(str, value, name, {"choices": choices}, out)
            return
        if number is not None and _is_number(value):
            _check_scalar(number, value, name, {**check, "choices": None}, out)
            return
        extra = f" or one of {', '.join(map(str, choices))}" if choices else ""
        out.append(f"{name} must be a number{extra}, got {_describe(value)}")
        return
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            out.append(f"{name} must be a list, got {_describe(value)}")
            return
        if len(args) == 2 and args[1] is Ellipsis:
            if check.get("nonempty") and not value:
                out.append(f"{name} must not be empty")
                return
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            out.append(f"{name} must have {len(args)} entries, got {len(value)}")
            return
        for i, (kind, item) in enumerate(zip(args, value, strict=True)):
            _check_scalar(kind, item, f"{name}[{i}]", check, out)
        return
    _check_scalar(hint, value, name, check, out)


def _check_scalar(kind: Any, value: Any, name: str, check: Mapping[str, Any], out: list[str]) -> None:
    if kind is bool:
        if not isinstance(value, bool):
            out.append(f"{name} must be true or false, got {_describe(value)}")
        return
    if kind is str:
        choices = check.get("choices")
        if not isinstance(value, str):
            out.append(f"{name} must be a string, got {_describe(value)}")
        elif check.get("nonempty") and not value:
            out.append(f"{name} must not be empty")
        elif choices and value not in choices:
            out.append(f"{name} must be one of {', '.join(map(str, choices))}, got {_describe(value)}")
        return
    if kind is int and not (isinstance(value, int) and not isinstance(value, bool)):
        out.append(f"{name} must be an integer, got {_describe(value)}")
        return
    if kind is float:
        if not _is_number(value):
            out.append(f"{name} must be a number, got {_describe(value)}")
            return
        if not math.isfinite(value):
            out.append(f"{name} must be finite, got {value}")
            return
    if kind not in (int, float):
        return
    lo, hi, above, below = check.get("lo"), check.get("hi"), check.get("above"), check.get("below")
    if lo is not None and value < lo:
        out.append(f"{name} must be >= {lo}, got {value}")
    elif hi is not None and value > hi:
        out.append(f"{name} must be <= {hi}, got {value}")
    elif above is not None and not value > above:
        out.append(f"{name} must be > {above}, got {value}")
    elif below is not None and not value < below:
        out.append(f"{name} must be < {below}, got {value}")


# --- sections -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """A frame's pose in its parent: translation (m) and roll, pitch, yaw (rad), R = Rz(y) Ry(p) Rx(r)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TopicsParams(Section, prefix="topics"):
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

    def _rules(self, at: str) -> Iterator[str]:
        first: dict[str, str] = {}  # one topic carries one role: its messages are read as that role's type
        for role, topic in self.roles().items():
            if topic in first:
                yield f"{at}.{role} names the same topic as {at}.{first[topic]} ({topic!r})"
            first.setdefault(topic, role)


@dataclass(frozen=True)
class CameraParams(Section, prefix="camera"):
    # used only when the recording has no /tf_static (or camera.source: params)
    world_to_camera_link: Pose = Pose(xyz=(0.0, 0.018, 0.435), rpy=(0.0, 0.0, 0.0))
    world_frame: str = spec("world", nonempty=True)
    optical_frame: str = spec("camera_color_optical_frame", nonempty=True)
    source: str = spec("calibrated", choices=("tf_static", "params", "calibrated"))


@dataclass(frozen=True)
class SyncParams(Section, prefix="sync"):
    max_joint_gap_s: float = spec(0.1, above=0.0, hi=3600.0)  # seconds: past an hour, a setting is a typo
    depth_tolerance_s: float = spec(0.005, lo=0.0, hi=3600.0)
    pairing_window_s: float = spec(1.0, above=0.0, hi=3600.0)  # to int64 ns: 1e308 would overflow
    method: str = spec("local_quadratic", choices=("linear", "local_quadratic"))
    # header stamp = sense time + offset: joints are taken at stamp - offset ("calibrated": from calibration)
    camera_time_offset_s: float | str = spec("calibrated", lo=-1.0, hi=1.0, choices=("calibrated",))


@dataclass(frozen=True)
class DetectParams(Section, prefix="detect"):
    """Thresholds of the LED detector (pipeline.vision.detect)."""

    core_min_value: int = spec(200, above=0, hi=255)  # HSV value (0-255) the saturated core must reach
    core_max_saturation: int = spec(110, above=0, hi=255)  # HSV saturation (0-255): the core is near-white
    halo_min_red_ratio: float = spec(1.35, above=1.0)  # mean R / max(mean G, mean B) in the ring around the core
    min_confidence: float = spec(0.5, lo=0.0, hi=1.0)  # below this the frame is led_not_found
    window_px: int = spec(7, lo=3, hi=64)  # half-size of the analysis window around a candidate
    core_min_contrast: float = spec(150.0, lo=0.0, below=255.0)  # the core's lowest channel above the background's
    occlusion_max_asymmetry: float = spec(0.13, above=0.0, hi=1.0)  # point asymmetry above which: led_occluded
    static_min_travel_px: float = spec(8.0, above=0.0)  # a site seen while a second detection travels this far
    jump_px: float = spec(6.0, above=0.0)  # this far from the line between its neighbours in time: a jump
    # LedTracker (the pipeline's detector): half-size of the window searched at full resolution around the
    # previous frame's LED (0: every frame is a full-frame search), and a full-frame search at least every
    # this many frames
    track_window_px: int = spec(40, lo=0)
    full_search_every: int = spec(10, lo=1)

    def _rules(self, at: str) -> Iterator[str]:
        if 0 < self.track_window_px < 16:
            yield f"{at}.track_window_px must be 0 (no tracking) or >= 16, got {self.track_window_px}"


@dataclass(frozen=True)
class DepthParams(Section, prefix="depth"):
    """Depth-at-LED settings (pipeline.vision.depth)."""

    window_px: int = spec(3, lo=0, hi=KEPT_WINDOW_HALF_PX)  # half-size of the square around the LED pixel
    min_valid_fraction: float = spec(0.3, above=0.0, hi=1.0)  # fewer pixels on the LED's surface: NaN
    min_m: float = spec(0.1, lo=0.0)  # depths outside [min_m, max_m] are invalid
    max_m: float = spec(3.0, above=0.0)

    def _rules(self, at: str) -> Iterator[str]:
        if not self.min_m < self.max_m:
            yield f"{at}.min_m must be < {at}.max_m, got {self.min_m} and {self.max_m}"

    @property
    def side_px(self) -> int:
        return 2 * self.window_px + 1


@dataclass(frozen=True)
class GateParams(Section, prefix="gate"):
    # metres; RMSE = sqrt((dx^2 + dy^2 + dz^2) / 3) ("auto": from the calibration's held-out residuals)
    allow_rmse: float | str = spec("auto", above=0.0, choices=("auto",))
    x_range: float = 1.0  # metres; camera-derived world x above this is out of range
    model: str = spec("calibrated", choices=("nominal", "calibrated"))
    # against the calibrated arm, a number for allow_rmse is a ceiling: the gate is the tighter of it and the
    # held-out residuals' bound ("auto"), so a file written for the nominal arm's 25 mm does not pass a detection
    # 2 cm off; false: the number as given
    bound_by_residuals: bool = True
    # against the calibrated arm, a frame whose residual (camera - FK) is off its neighbours' by more than the
    # recording's neighbour threshold is rmse_above_gate (off_neighbours): a wrong detection within a gate
    # widened by what the DH cannot model (pipeline/gate/checks.py neighbour_rmse); false: no such check
    neighbour_check: bool = True


@dataclass(frozen=True)
class SplitFractions:
    train: float = spec(0.8, lo=0.0, hi=1.0)
    val: float = spec(0.1, lo=0.0, hi=1.0)
    test: float = spec(0.1, lo=0.0, hi=1.0)

    def _rules(self, at: str) -> Iterator[str]:
        if abs(self.train + self.val + self.test - 1.0) > 1e-6:
            yield f"{at} must sum to 1"

    def as_dict(self) -> dict[str, float]:
        return {"train": self.train, "val": self.val, "test": self.test}


@dataclass(frozen=True)
class SplitParams(Section, prefix="split"):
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
class DwellParams(Section, prefix="dwells"):
    """``dwells:``: one averaged sample per dwell trajectory (pipeline/split/dwells.py), dwells.parquet."""

    min_frames: int = spec(5, lo=1)  # fewer frames used: too_few_frames
    max_spread_m: float = spec(0.002, above=0.0)  # spread_m above this: spread_above_gate
    outlier_sigmas: float = spec(3.0, above=0.0)  # frames farther from the dwell's median are not averaged
    train: bool = False  # train on each ok dwell's averaged sample in place of its frames
    calibrate_weights: bool = False  # calibration weighs each dwell's frames by its measured spread


@dataclass(frozen=True)
class SeedRecipe:
    epochs: int = spec(50, lo=1)
    batch_size: int = spec(32, lo=1)
    learning_rate: float = spec(0.001, above=0.0)


@dataclass(frozen=True)
class TrainParams(Section, prefix="train"):
    """``train:`` as pipeline.learning.train uses it (architecture and activation names are models')."""

    label_source: str = spec("fk", choices=("fk", "camera", "calibrated"))
    architecture: str = spec("default", choices=("default", "seed"))
    fk_residual: bool = True  # default architecture: FK = the label robot's analytic FK + a learned residual
    hidden: tuple[int, ...] = spec((64, 64), lo=1, nonempty=True)
    ik_hidden: tuple[int, ...] = spec((128, 128), lo=1, nonempty=True)
    activation: str = spec("silu", choices=("relu", "silu", "gelu", "tanh"))
    epochs: int = spec(100, lo=1)
    ik_epochs: int = spec(40, lo=1)
    batch_size: int = spec(256, lo=1)
    learning_rate: float = spec(0.003, above=0.0)
    weight_decay: float = spec(0.0001, lo=0.0)
    patience: int = spec(5, lo=1)
    seed: int = 42
    synth_samples: int = spec(5000, lo=0)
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
    ik_refine_retry_seeds: int = spec(48, lo=0)  # more starts, only for poses still beyond ik_tolerance_m after those
    ik_tolerance_m: float = spec(0.001, above=0.0)  # ik.onnx's no_solution: true where FK(IK) misses by more ...
    ik_tolerance_deg: float = spec(1.0, above=0.0)  # ... or by more than this geodesic angle
    calibrated_robot: str = ""  # label_source calibrated: a calibration's robot.yaml or folder ("": the run's)


@dataclass(frozen=True)
class QaParams(Section, prefix="qa"):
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

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")  # scipy.optimize.least_squares losses
FIT_GROUPS = ("camera", "time_offset", "joint_offset", "a", "alpha", "d", "tool")


@dataclass(frozen=True)
class CalibrateParams(Section, prefix="calibrate"):
    """``calibrate:`` (pipeline/calibration/fit.py uses it). Defaults keep the behaviour without calibration
    (disabled)."""

    enabled: bool = False
    loss: str = spec("cauchy", choices=LOSSES)  # robust loss (cauchy: far outliers weigh ~nothing)
    f_scale_m: float = spec(0.002, above=0.0)  # residual (m) beyond which the loss turns robust
    fit: tuple[str, ...] = spec(FIT_GROUPS, choices=FIT_GROUPS)  # which parameter groups to estimate
    max_time_offset_s: float = spec(0.1, lo=0.0)  # |camera time offset| bound (the scan's range)
    time_offset_step_s: float = spec(0.001, above=0.0)  # the residual-vs-offset scan's step
    min_moving_frames: int = spec(30, lo=1)  # fewer frames with the LED moving >= 2 cm/s: the offset stays fixed
    holdout_fraction: float = spec(0.2, lo=0.0, below=1.0)  # share of trajectories held out for validation
    seed: int = 42
    prior_length_m: float = spec(0.01, above=0.0)  # prior std of a, d and the tool about nominal
    prior_angle_rad: float = spec(0.02, above=0.0)  # prior std of zero offsets and twists about nominal
    max_joint_gap_s: float = spec(0.1, above=0.0)  # frames whose joints span a larger gap are not used
    max_frames: int = spec(50000, lo=1)  # more usable frames than this: an even subsample is fitted
    max_nfev: int = spec(100, lo=1)
    camera_moves: bool = True  # look for camera moves in the residuals; a segment per pose (calibration/moves.py)
    move_threshold: float = spec(40.0, above=0.0)  # two-segment statistic T above which a step is a camera move


# --- the config -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Params(Section):
    """Checked parameters of a run. Sections are typed; ``base_dir`` resolves relative paths."""

    robot: str = spec("robots/hex7bot_left.yaml", nonempty=True)  # relative to the params file
    recordings: str = spec("recordings", nonempty=True)  # what the DVC pipeline processes
    topics: TopicsParams = TopicsParams()
    camera: CameraParams = CameraParams()
    sync: SyncParams = SyncParams()
    detect: DetectParams = DetectParams()
    depth: DepthParams = DepthParams()
    gate: GateParams = GateParams()
    split: SplitParams = SplitParams()
    dwells: DwellParams = DwellParams()
    train: TrainParams = TrainParams()
    qa: QaParams = QaParams()
    calibrate: CalibrateParams = CalibrateParams()
    base_dir: Path = field(default=Path("."), metadata={"internal": True})
    source: str | None = field(default=None, metadata={"internal": True})

    @property
    def raw(self) -> dict[str, Any]:
        """The parameters as plain YAML-like data (what params.yaml says)."""
        return plain(self)

    def section(self, name: str) -> dict[str, Any]:
        """One section as plain data (what summary.json's ``params`` records)."""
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


def params_from_dict(data: Any, base_dir: str | Path = ".", source: str | None = None) -> Params:
    """Build and check the whole config; every problem in one :class:`ConfigError`."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError("params must be a mapping", path=source)
    reader = _Reader()
    built = reader.section(Params, data, "", base_dir=Path(base_dir), source=source)
    if reader.problems or built is _BAD:
        raise ConfigError("invalid params: " + "; ".join(reader.problems), path=source)
    return built


def load_params(path: str | Path | None) -> Params:
    """Load a params file (None: built-in defaults relative to the working directory)."""
    if path is None:
        return params_from_dict({}, base_dir=Path.cwd())
    path = Path(path)
    data = read_yaml(path, "params file")
    return params_from_dict(data, base_dir=path.resolve().parent, source=str(path))


# --- what the calibration switches ask for (here, so the stages before calibrate do not import it) -----------


# gate.allow_rmse "auto" against the nominal model (and before a calibration exists): the CONTRACT's gate
NOMINAL_ALLOW_RMSE_M = 0.025
# the floor of the gates derived from residuals (gate.allow_rmse auto, the neighbour check): depth noise and
# sub-pixel detection do not shrink below about a millimetre, and 1.5 mm RMSE still rejects a detection 5 mm off
RESIDUAL_GATE_FLOOR_M = 0.0015


def allow_rmse_m(gate: GateParams, auto_m: float | None = None) -> float:
    """The gate's RMSE threshold in metres: the number params give, else (``auto``) ``auto_m`` (what the
    calibration derived from its held-out residuals, given only when the gate uses the calibrated arm) or,
    without one, :data:`NOMINAL_ALLOW_RMSE_M`. With ``auto_m`` and ``gate.bound_by_residuals`` a number is a
    ceiling: the tighter of the two."""
    if isinstance(gate.allow_rmse, int | float) and not isinstance(gate.allow_rmse, bool):
        number = float(gate.allow_rmse)
        return min(number, float(auto_m)) if auto_m is not None and gate.bound_by_residuals else number
    return NOMINAL_ALLOW_RMSE_M if auto_m is None else float(auto_m)


def wants_calibration(params: Params) -> bool:
    """Whether a run must calibrate: asked for, or a stage is told to use the calibration."""
    return (
        params.calibrate.enabled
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
    if gate.allow_rmse == "auto":
        gate = dataclasses.replace(gate, allow_rmse=NOMINAL_ALLOW_RMSE_M)
    return params.replace(camera=camera, sync=sync, gate=gate)
