"""A synthetic lab session: the arm jogged between in-view waypoints, watched by an RGB-D camera.

``plan_session`` decides everything that is not a pixel (stamps, joints, the true LED, events, the
online node's estimates, the truth table); ``simulate_session`` renders the frames as their messages
come due in log-time order and writes the recording plus ``<stem>.truth.parquet`` beside it.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline.errors import ConfigError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import Robot, load_robot
from pipeline.geometry.transforms import OPTICAL2LINK_ROTATION, FloatArray, apply_transform
from pipeline.io.atomic import check_writable_beside
from pipeline.io.tables import POSE_COLUMNS, write_parquet
from pipeline.params import NOMINAL_ALLOW_RMSE_M, Params, load_params
from pipeline.simulate.camera import SimCamera, d435_camera
from pipeline.simulate.effects import (
    BLUR_SAMPLES,
    JAW_RADIUS_PX,
    JAW_RGB,
    REFLECTION_SPREAD,
    TABLE_RGB,
    SceneEffects,
    emission_bounds,
    jaw_cover,
    jaw_offset_for,
    led_emission_patch,
    smooth_gain,
    table_coverage,
    textured_room,
)
from pipeline.simulate.messages import (
    CameraInfoRecord,
    CompressedImageRecord,
    Header,
    ImageRecord,
    JointStateRecord,
    PointStampedRecord,
    Record,
    TFMessageRecord,
    TransformRecord,
)
from pipeline.simulate.motion import (
    ArmErrors,
    MotionConfig,
    PhysicalArm,
    Trajectory,
    perturbed_robot,
    plan_trajectory,
    quantise,
    wander_trajectory,
)
from pipeline.simulate.render import (
    DISTRACTOR_KINDS,
    Distractor,
    NoiseFields,
    _window,
    color_base,
    depth_base,
    draw_depth_patch,
    draw_scene,
)
from pipeline.simulate.writers import BAG_COMPRESSIONS, FORMAT_IS_FILE, FORMATS, MCAP_COMPRESSIONS, open_writer

PROJECT_ROOT = Path(__file__).resolve().parents[2]
COLOR_ENCODINGS = ("rgb8", "bgr8", "jpeg")
DEPTH_ENCODINGS = ("16UC1", "32FC1")
DEPTH_BACKGROUNDS = ("wall", "backdrop")
JPEG_FORMAT = "rgb8; jpeg compressed bgr8"  # image_transport's CompressedImage.format for a colour JPEG
GRIPPER_JOINT = "gripper"
GRIPPER_POSITION_RAD = 0.42
CAMERA_LINK_FRAME = "camera_link"
# Extra joint messages before the first and after the last camera frame.
JOINT_LEAD_S = 0.4
# The LED is drawn only with at least this many pixels to the border (the detector needs its window).
VISIBLE_MARGIN_PX = 8.0
# Truth statuses this close to a gate threshold may flip under the camera's millimetre-level error.
NEAR_GATE_RMSE_M = 0.002
NEAR_GATE_X_M = 0.005
EVENT_KINDS = ("led_hidden", "depth_hole", "depth_dropped", "joint_gap", "led_out_of_view")
N_JOINTS = 6


@dataclass(frozen=True)
class SimConfig:
    """Everything that shapes a simulated session. Same config -> same recording, byte for byte.

    Gate and sync figures (``allow_rmse``, ``x_range``, ``max_joint_gap_s``), topics, frame names and
    the camera position come from the params file (``params_path``; None: built-in defaults) unless
    set here. ``camera_rpy`` defaults to a 0.52 rad (30 degree) downward pitch: the nominal arm's
    LED never reaches the view of a level camera at (0, 0.018, 0.435). The pose is recorded in
    /tf_static; a recording without it needs params whose ``camera.world_to_camera_link`` matches.
    """

    duration_s: float = 20.0
    seed: int = 0
    width: int = 640
    height: int = 480
    color_encoding: str = "rgb8"  # rgb8 | bgr8 | jpeg (sensor_msgs/CompressedImage on the color topic)
    depth_encoding: str = "16UC1"  # 16UC1 (mm) | 32FC1 (m)
    fmt: str = "mcap"  # mcap | mcap-ros1 | bag | rosbag2 | rosbag2-mcap
    robot_path: str | None = None  # None: the params' robot (robots/hex7bot_left.yaml)
    params_path: str | None = None
    events: bool = True  # LED hidden, depth holes, dropped depth frames, joint_states gaps
    write_tf_static: bool = True
    compression: str = "zstd"  # MCAP chunks: zstd | lz4 | none
    bag_compression: str = "lz4"  # ROS 1 bag chunks: lz4 | bz2 | none (rosbag2 storage is uncompressed)
    jpeg_quality: int = 90
    # Timing
    start_time_ns: int = 1_763_348_500_000_000_000
    camera_rate_hz: float = 30.0
    joint_rate_hz: float = 50.0
    camera_jitter_s: float = 0.0015
    joint_jitter_s: float = 0.0003
    image_latency_s: tuple[float, float] = (0.030, 0.045)
    joint_latency_s: tuple[float, float] = (0.001, 0.003)
    online_latency_s: tuple[float, float] = (0.048, 0.065)
    # Camera
    camera_xyz: tuple[float, float, float] | None = None  # None: params camera.world_to_camera_link.xyz
    camera_rpy: tuple[float, float, float] | None = (0.0, 0.52, 0.0)  # None: the params' rpy
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)  # plumb_bob k1 k2 p1 p2 k3
    led_radius_m: float = 0.0014  # apparent LED bloom radius; pixels = this * fx / depth
    color_noise_sigma: float = 3.0
    color_background: float = 14.0
    depth_noise_m: float = 0.001  # on the gripper around the LED; the wall behind gets 3x this
    depth_background: str = "wall"  # wall: a far wall at ~1.6 m | backdrop: a black backdrop (no returns, 0)
    n_dull_red: int = 2
    n_glint: int = 2
    effects: SceneEffects = field(default_factory=SceneEffects)  # hard-scene options (default: the clean scene)
    # The physical arm (fixed across sessions by arm_seed, like one real arm in one lab)
    arm_seed: int = 3
    arm_errors: ArmErrors = field(default_factory=ArmErrors)
    sag_rad_per_m: tuple[float, ...] = (0.0, 0.22, 0.22, 0.0, 0.1, 0.0)
    motion: MotionConfig = field(default_factory=MotionConfig)
    encoder_resolution_rad: float = 2.0 * math.pi / 4096.0  # 12-bit encoders, as the lab's joint logs show
    right_arm: bool = True  # also publish /right_arm/joint_states (robots/hex7bot_right.yaml beside the robot)
    # Events (fractions of colour frames, when events=True)
    led_hidden_fraction: float = 0.03
    depth_hole_fraction: float = 0.03
    depth_drop_fraction: float = 0.025
    joint_gap_fraction: float = 0.03
    joint_gap_s: tuple[float, float] = (0.15, 0.35)
    online_fraction: float = 0.5  # share of usable frames the online node publishes a position for
    # Overrides of params figures used for expected_status
    allow_rmse: float | None = None
    x_range: float | None = None
    max_joint_gap_s: float | None = None
    # Calibration targets (issue 11): header stamp = sense time + this offset (a driver stamping on arrival),
    # and a /tf_static off the true camera pose by this transform (in camera_link)
    camera_time_offset_s: float = 0.0
    tf_static_error_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tf_static_error_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The other arm's LED (issue 23): a second LED as bright and as blurred as the tracked one (same apparent
    # radius, same exposure), circling it on its own path whose distance from it swings between these bounds
    # (px at 640 wide), so that it passes within tens of pixels; its own random stream (the rest unchanged)
    second_led: bool = False
    second_led_distance_px: tuple[float, float] = (15.0, 70.0)
    # A bumped tripod (issue 23): from sense time ``camera_move_time_s`` (s after the first frame's nominal
    # time; 0: the whole session, as a move between two recordings) the true camera_link pose is the pose
    # before it composed with this step (in camera_link, metres and radians); /tf_static keeps the pose before
    # it. None: a fixed camera (nothing else changes, byte for byte).
    camera_move_time_s: float | None = None
    camera_move_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_move_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        problems: list[str] = []
        if not self.duration_s > 0:
            problems.append("duration_s must be > 0")
        if self.width < 64 or self.height < 48:
            problems.append(f"image size {self.width}x{self.height} is too small (at least 64x48)")
        if self.color_encoding not in COLOR_ENCODINGS:
            problems.append(f"color_encoding must be one of {', '.join(COLOR_ENCODINGS)}")
        if self.depth_encoding not in DEPTH_ENCODINGS:
            problems.append(f"depth_encoding must be one of {', '.join(DEPTH_ENCODINGS)}")
        if self.depth_background not in DEPTH_BACKGROUNDS:
            problems.append(f"depth_background must be one of {', '.join(DEPTH_BACKGROUNDS)}")
        if self.fmt not in FORMATS:
            problems.append(f"fmt must be one of {', '.join(FORMATS)}")
        if self.compression not in MCAP_COMPRESSIONS:
            problems.append(f"compression must be one of {', '.join(MCAP_COMPRESSIONS)}")
        if self.bag_compression not in BAG_COMPRESSIONS:
            problems.append(f"bag_compression must be one of {', '.join(BAG_COMPRESSIONS)}")
        if not 1 <= self.jpeg_quality <= 100:
            problems.append("jpeg_quality must be in 1..100")
        if not (self.camera_rate_hz > 0 and self.joint_rate_hz > 0):
            problems.append("rates must be > 0")
        if len(self.distortion) != 5:
            problems.append("distortion must be (k1, k2, p1, p2, k3)")
        if len(self.sag_rad_per_m) != N_JOINTS:
            problems.append(f"sag_rad_per_m needs {N_JOINTS} values")
        low, high = self.second_led_distance_px
        if not 0 < low <= high:
            problems.append("second_led_distance_px must be (low, high) with 0 < low <= high")
        if self.camera_move_time_s is not None and not 0 <= self.camera_move_time_s < self.duration_s:
            problems.append(
                f"camera_move_time_s must be in [0, duration_s {self.duration_s:g}), got {self.camera_move_time_s:g}"
            )
        if problems:
            raise ConfigError("invalid simulation config: " + "; ".join(problems))

    @classmethod
    def from_cli_options(
        cls,
        *,
        fmt: str = "mcap",
        duration: float = 20.0,
        seed: int = 0,
        width: int = 640,
        height: int = 480,
        color: str = "raw",
        depth: str = "16UC1",
        robot: str | Path | None = None,
        params: str | Path | None = None,
        events: bool = True,
        tf_static: bool = True,
        depth_background: str = "wall",
        second_led: bool = False,
        camera_move: str | None = None,
        **overrides: Any,
    ) -> SimConfig:
        """The config for ``armpipe simulate``'s options, named as the command names them (``--color raw|jpeg``,
        raw: rgb8; ``--no-events``: ``events=False``; ``--camera-move T,DX,DY,DZ,DROLL,DPITCH,DYAW`` in s, mm
        and degrees, see :func:`camera_move_fields`): the command builds its config here and nowhere else, so
        an option cannot be parsed and then dropped."""
        color_encoding = {"raw": "rgb8"}.get(color, color)
        if camera_move is not None:
            overrides = {**camera_move_fields(camera_move), **overrides}
        return cls(
            duration_s=float(duration),
            seed=int(seed),
            width=int(width),
            height=int(height),
            color_encoding=color_encoding,
            depth_encoding=depth,
            fmt=fmt,
            robot_path=str(robot) if robot is not None else None,
            params_path=str(params) if params is not None else None,
            events=events,
            write_tf_static=tf_static,
            depth_background=depth_background,
            second_led=bool(second_led),
            **overrides,
        )


def camera_move_fields(text: str) -> dict[str, Any]:
    """SimConfig fields of ``--camera-move T,DX,DY,DZ[,DROLL,DPITCH,DYAW]``: the time (s after the start), the
    step's translation (mm) and rotation (degrees, roll pitch yaw) in camera_link; omitted trailing values are 0."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if not 1 <= len(values) <= 7 or not all(math.isfinite(v) for v in values):
        raise ConfigError(
            f"--camera-move {text!r}: expected T,DX,DY,DZ[,DROLL,DPITCH,DYAW] (s, mm, degrees), e.g. 10,2,0,0"
        )
    values += [0.0] * (7 - len(values))
    return {
        "camera_move_time_s": values[0],
        "camera_move_xyz": tuple(v / 1000.0 for v in values[1:4]),
        "camera_move_rpy": tuple(math.radians(v) for v in values[4:7]),
    }


@dataclass(frozen=True)
class SimResult:
    recording: Path
    truth: Path
    n_frames: int


@dataclass(frozen=True)
class Topics:
    joint_states: str
    right_joint_states: str
    color: str
    depth: str
    camera_info: str
    deprojected: str
    tf_static: str


@dataclass
class HardPlan:
    """Per colour frame [F] what the hard-scene effects (``SimConfig.effects``) do to it."""

    gain: FloatArray  # auto-exposure gain
    led_sub_uv: FloatArray  # [F, K, 2] the LED at sub-exposure times (K = 1 without blur)
    blur_px: FloatArray  # length of the LED's path during the exposure
    reflection_uv: FloatArray  # [F, 2] the reflection's centre (mid-exposure)
    reflection_sub_uv: FloatArray  # [F, K, 2]
    reflection_visible: NDArray[np.bool_]
    occluded: NDArray[np.bool_]  # a jaw edge covers part of the LED
    jaw_angle: FloatArray  # direction (rad, image u towards v) from the LED to the jaw
    jaw_offset_px: FloatArray  # the jaw edge's distance from the LED centre along that direction
    occluded_fraction: FloatArray  # share of the LED's light the jaw hides (0: none)
    table_z: float  # world z of the table top
    table_far_x: float  # world x of the table's far edge


@dataclass
class SessionPlan:
    """Everything about a session except its pixels. Arrays are per colour frame [F] unless named."""

    config: SimConfig
    topics: Topics
    world_frame: str
    optical_frame: str
    camera: SimCamera
    robot: Robot
    arm: PhysicalArm
    trajectory: Trajectory
    frame_stamp_ns: NDArray[np.int64]
    color_log_ns: NDArray[np.int64]
    depth_log_ns: NDArray[np.int64]
    info_log_ns: NDArray[np.int64]
    led_uv: FloatArray
    led_depth_m: FloatArray
    led_radius_px: FloatArray
    led_visible: NDArray[np.bool_]
    depth_present: NDArray[np.bool_]
    depth_hole: NDArray[np.bool_]
    online: NDArray[np.bool_]
    online_xyz: FloatArray
    online_log_ns: NDArray[np.int64]
    joint_names: tuple[str, ...]  # message order
    joint_stamp_ns: NDArray[np.int64]
    joint_log_ns: NDArray[np.int64]
    joint_position: FloatArray  # [J, 7] in message order
    joint_velocity: FloatArray
    right_stamp_ns: NDArray[np.int64]
    right_log_ns: NDArray[np.int64]
    right_position: FloatArray
    right_velocity: FloatArray
    distractors: tuple[Distractor, ...]
    truth: pd.DataFrame = field(repr=False)
    tf_static_link2world: FloatArray | None = field(default=None, repr=False)  # None: the true pose
    hard: HardPlan | None = None  # per-frame hard-scene effects (None: the clean scene)
    # the other arm's LED per frame (None: no second LED): its pixel, and whether it is drawn
    second_uv: FloatArray | None = None
    second_visible: NDArray[np.bool_] | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frame_stamp_ns)

    @property
    def tf_stamp_ns(self) -> int:
        return int(self.config.start_time_ns - int(JOINT_LEAD_S * 1e9))


def _resolve(path: str | Path, base: Path) -> Path:
    """A path as given, else relative to ``base``, else relative to the project root."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    for root in (base, PROJECT_ROOT):
        if (root / p).exists():
            return root / p
    return p


def _load_inputs(config: SimConfig) -> tuple[Params, Robot, Robot | None]:
    params = load_params(config.params_path)
    robot_path = _resolve(config.robot_path, Path.cwd()) if config.robot_path else params.robot_path
    if not config.robot_path and not robot_path.exists():
        robot_path = _resolve(params.robot, params.base_dir)
    robot = load_robot(robot_path)
    right = None
    if config.right_arm:
        right_path = robot_path.with_name(robot_path.name.replace("left", "right"))
        if right_path != robot_path and right_path.exists():
            right = load_robot(right_path)
    return params, robot, right


def _topics(params: Params) -> Topics:
    t = params.topics
    right = t.joint_states.replace("left", "right") if "left" in t.joint_states else "/right_arm/joint_states"
    return Topics(
        joint_states=t.joint_states,
        right_joint_states=right,
        color=t.color,
        depth=t.depth,
        camera_info=t.camera_info,
        deprojected=t.deprojected or "/camera/deprojection_position",
        tf_static=t.tf_static or "/tf_static",
    )


def _stamps_ns(start_ns: int, t_s: FloatArray) -> NDArray[np.int64]:
    return start_ns + np.round(t_s * 1e9).astype(np.int64)


def _latency_ns(rng: np.random.Generator, n: int, bounds: tuple[float, float]) -> NDArray[np.int64]:
    return np.round(rng.uniform(bounds[0], bounds[1], n) * 1e9).astype(np.int64)


def _windows(
    rng: np.random.Generator,
    eligible: NDArray[np.bool_],
    taken: NDArray[np.bool_],
    target: int,
    length: tuple[int, int],
) -> NDArray[np.bool_]:
    """Disjoint frame windows of ``length`` frames inside ``eligible & ~taken`` until ``target`` frames."""
    out = np.zeros_like(eligible)
    n = len(eligible)
    for _ in range(200):
        if out.sum() >= target:
            break
        size = int(rng.integers(length[0], length[1] + 1))
        start = int(rng.integers(0, max(n - size, 1)))
        window = slice(start, start + size)
        if eligible[window].all() and not (taken[window].any() or out[max(start - 3, 0) : start + size + 3].any()):
            out[window] = True
    return out


def _interpolate(
    sample_ns: NDArray[np.int64], values: FloatArray, query_ns: NDArray[np.int64]
) -> tuple[FloatArray, FloatArray]:
    """Linear interpolation of sorted samples at query stamps (NaN without a sample on both sides), and the
    larger distance (s) from each query to the samples either side (inf without one), as sync computes it."""
    n = len(sample_ns)
    lo = np.searchsorted(sample_ns, query_ns, side="right") - 1  # last sample at or before
    hi = np.searchsorted(sample_ns, query_ns, side="left")  # first sample at or after
    both = (lo >= 0) & (hi < n)
    lo_c, hi_c = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    before = (query_ns - sample_ns[lo_c]).astype(np.float64)
    after = (sample_ns[hi_c] - query_ns).astype(np.float64)
    span = before + after
    w = np.divide(before, span, out=np.zeros_like(span), where=span > 0)
    out = values[lo_c] + (values[hi_c] - values[lo_c]) * w[:, None]
    out[~both] = np.nan
    gap = np.where(both, np.maximum(before, after) * 1e-9, np.inf)
    return out, gap


def plan_session(config: SimConfig, recording: str = "") -> SessionPlan:
    """Decide the whole session (no pixels): timing, motion, true LED, events and the truth table."""
    params, robot, right_robot = _load_inputs(config)
    topics = _topics(params)
    w2c = params.camera.world_to_camera_link
    camera = d435_camera(
        config.width,
        config.height,
        config.camera_xyz if config.camera_xyz is not None else w2c.xyz,
        config.camera_rpy if config.camera_rpy is not None else w2c.rpy,
        config.distortion,
    )
    gate, sync = params.gate, params.sync
    # the truth's statuses use the CONTRACT's gate against the nominal arm ("auto" is a calibrated gate)
    gate_rmse = gate.allow_rmse if isinstance(gate.allow_rmse, int | float) else NOMINAL_ALLOW_RMSE_M
    allow_rmse = config.allow_rmse if config.allow_rmse is not None else float(gate_rmse)
    x_range = config.x_range if config.x_range is not None else gate.x_range
    max_gap_s = config.max_joint_gap_s if config.max_joint_gap_s is not None else sync.max_joint_gap_s

    seq = np.random.SeedSequence([config.seed, 0x5E55])
    rng_motion, rng_time, rng_events, rng_online, rng_scene, rng_right = (
        np.random.default_rng(s) for s in seq.spawn(6)
    )
    arm = PhysicalArm(
        perturbed_robot(robot, config.arm_errors, np.random.default_rng([config.arm_seed, 0xA53])),
        np.asarray(config.sag_rad_per_m, dtype=np.float64),
    )
    motion = config.motion
    trajectory = plan_trajectory(
        arm, camera, config.duration_s + JOINT_LEAD_S, motion, rng_motion, start_s=-JOINT_LEAD_S
    )

    # Colour frame stamps (sense time) with jitter; log times lag.
    n_frames = max(math.floor(config.duration_s * config.camera_rate_hz), 1)
    frame_t = np.arange(n_frames) / config.camera_rate_hz
    frame_t = frame_t + np.clip(rng_time.normal(0.0, config.camera_jitter_s, n_frames), -0.004, 0.004)
    frame_ns = _stamps_ns(config.start_time_ns, frame_t)
    color_log = frame_ns + _latency_ns(rng_time, n_frames, config.image_latency_s)
    depth_log = frame_ns + _latency_ns(rng_time, n_frames, config.image_latency_s)
    info_log = color_log + 200_000

    # Joint samples (left arm): 50 Hz from before the first frame to after the last.
    span_s = config.duration_s + 2 * JOINT_LEAD_S
    n_joint = math.floor(span_s * config.joint_rate_hz) + 1
    joint_t = -JOINT_LEAD_S + np.arange(n_joint) / config.joint_rate_hz
    joint_t = joint_t + np.clip(rng_time.normal(0.0, config.joint_jitter_s, n_joint), -0.001, 0.001)
    joint_ns_all = _stamps_ns(config.start_time_ns, joint_t)
    joint_t = (joint_ns_all - config.start_time_ns) * 1e-9

    # The true LED at every frame stamp.
    q_servo = trajectory.servo_joints(
        frame_t,
        servo_lag_s=motion.servo_lag_s,
        ring_hz=motion.ring_hz,
        ring_decay_s=motion.ring_decay_s,
        ring_fraction=motion.ring_fraction,
    )
    q_true = arm.true_joints(q_servo)
    led_world = arm.led_world(q_servo)
    view = _camera_move_view(config, camera, n_frames)
    led_uv, led_depth = camera.project(_seen(led_world, view))
    in_view = camera.in_view(led_uv, led_depth, VISIBLE_MARGIN_PX, (0.1, 3.0))
    led_radius_px = np.maximum(config.led_radius_m * camera.K[0, 0] / np.maximum(led_depth, 0.05), 1.2)

    # Events.
    hidden = np.zeros(n_frames, dtype=bool)
    hole = np.zeros(n_frames, dtype=bool)
    dropped = np.zeros(n_frames, dtype=bool)
    gap_frames = np.zeros(n_frames, dtype=bool)
    keep_joint = np.ones(n_joint, dtype=bool)
    if config.events:
        eligible = in_view.copy()
        eligible[:3] = False
        eligible[-3:] = False
        taken = np.zeros(n_frames, dtype=bool)

        def target(fraction: float) -> int:
            return max(1, round(fraction * n_frames)) if fraction > 0 else 0

        hidden_eligible = eligible
        if config.effects.reflection > 0:  # hide the LED where its reflection shows (the hard case)
            with_reflection = eligible & _reflection_in_view(config, camera, arm, trajectory, frame_t, led_world, view)
            hidden_eligible = with_reflection if with_reflection.sum() >= 12 else eligible
        hidden = _windows(rng_events, hidden_eligible, taken, target(config.led_hidden_fraction), (3, 10))
        taken |= hidden
        hole = _windows(rng_events, eligible, taken, target(config.depth_hole_fraction), (3, 10))
        taken |= hole
        n_drop = target(config.depth_drop_fraction)
        free = np.flatnonzero(eligible & ~taken)
        if n_drop and len(free):
            dropped[rng_events.choice(free, min(n_drop, len(free)), replace=False)] = True
        taken |= dropped
        n_gap_target = target(config.joint_gap_fraction)
        for _ in range(100):
            if gap_frames.sum() >= n_gap_target:
                break
            length = rng_events.uniform(*config.joint_gap_s)
            centre = rng_events.uniform(frame_t[5], frame_t[-5]) if n_frames > 10 else frame_t[n_frames // 2]
            removed = (joint_t > centre - length / 2) & (joint_t < centre + length / 2)
            if not removed.any():
                continue
            first, last = np.flatnonzero(removed)[[0, -1]]
            lo_t = joint_t[max(first - 1, 0)]
            hi_t = joint_t[min(last + 1, n_joint - 1)]
            inside = (frame_t > lo_t) & (frame_t < hi_t)
            margin = (frame_t > lo_t - 0.1) & (frame_t < hi_t + 0.1)
            if (taken & margin).any() or not (eligible | ~in_view)[inside].all():
                continue
            keep_joint &= ~removed
            gap_frames |= inside
            taken |= margin
        # Frames whose LED is naturally out of view are not events of their own kind above.
    depth_present = ~dropped
    led_visible = in_view & ~hidden

    # Reported joint_states: quantised commanded joints, fixed shuffled name order, a gripper.
    q_cmd, qd_cmd = trajectory.commanded(joint_t)
    if config.effects.encoder_noise_rad > 0:
        noise_rng = np.random.default_rng([config.seed, 0xE7C])
        q_cmd = q_cmd + noise_rng.normal(0.0, config.effects.encoder_noise_rad, q_cmd.shape)
    reported = quantise(q_cmd, config.encoder_resolution_rad)
    gripper = quantise(np.array([GRIPPER_POSITION_RAD]), config.encoder_resolution_rad)[0]
    chain_names = list(robot.joint_names)
    names_all = [*chain_names, GRIPPER_JOINT]
    order = np.random.default_rng([config.seed, 0x0D3]).permutation(len(names_all))
    joint_names = tuple(names_all[i] for i in order)
    pos_chain = np.hstack([reported, np.full((n_joint, 1), gripper)])
    vel_chain = np.hstack([np.round(qd_cmd, 6), np.zeros((n_joint, 1))])
    joint_ns = joint_ns_all[keep_joint]
    joint_log = joint_ns + _latency_ns(rng_time, len(joint_ns), config.joint_latency_s)
    joint_position = pos_chain[keep_joint][:, order]
    joint_velocity = vel_chain[keep_joint][:, order]

    # The right arm: same rate, its own slow motion (not watched).
    if right_robot is not None:
        right_traj = wander_trajectory(right_robot, span_s, rng_right, start_s=-JOINT_LEAD_S)
        right_t = joint_t + 0.007
        rq, rqd = right_traj.commanded(right_t)
        right_ns = _stamps_ns(config.start_time_ns, right_t)
        right_log = right_ns + _latency_ns(rng_right, n_joint, config.joint_latency_s)
        right_position = np.hstack([quantise(rq, config.encoder_resolution_rad), np.full((n_joint, 1), gripper)])
        right_position = right_position[:, order]
        right_velocity = np.hstack([np.round(rqd, 6), np.zeros((n_joint, 1))])[:, order]
    else:
        right_ns = right_log = np.zeros(0, dtype=np.int64)
        right_position = right_velocity = np.zeros((0, len(names_all)))

    # Truth: what a correct pipeline should find per colour frame.
    joints_at_frames, gap_s = _interpolate(joint_ns, pos_chain[keep_joint][:, :N_JOINTS], frame_ns)
    pose = forward_pose(robot, joints_at_frames)
    rmse = np.sqrt(((pose[:, :3] - led_world) ** 2).sum(axis=1) / 3.0)
    depth_ok = depth_present & ~hole
    status = np.select(
        [~led_visible, ~depth_ok, ~(gap_s <= max_gap_s), led_world[:, 0] > x_range, ~(rmse <= allow_rmse)],
        ["led_not_found", "depth_invalid", "no_joint_state", "x_out_of_range", "rmse_above_gate"],
        default="accepted",
    )
    event = np.full(n_frames, None, dtype=object)
    event[~in_view] = "led_out_of_view"
    event[hidden] = "led_hidden"
    event[hole] = "depth_hole"
    event[dropped] = "depth_dropped"
    event[gap_frames] = "joint_gap"
    segment_id = trajectory.segment_index(frame_t)
    # The continuous signal that joint_states samples (commanded joints at the frame's own stamp), what sync
    # must recover; joint_N above is that signal's samples interpolated, the pipeline's reference method.
    q_encoder, _ = trajectory.commanded((frame_ns - config.start_time_ns) * 1e-9)

    # The online node (rs2Point3DLocator): brightest red pixel, one depth pixel, latest depth frame.
    online = led_visible & depth_ok & (rng_online.random(n_frames) < config.online_fraction)
    angle = rng_online.uniform(0.0, 2.0 * np.pi, n_frames)
    pick_uv = np.round(led_uv + (led_radius_px + 0.5)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1))
    use_previous = (rng_online.random(n_frames) < 0.4) & (np.arange(n_frames) > 0)
    depth_used = np.where(use_previous, np.roll(led_depth, 1), led_depth)
    depth_used = np.round((depth_used + 0.004 + rng_online.normal(0.0, 0.002, n_frames)) * 1000.0) / 1000.0
    ray = np.stack(
        [
            (pick_uv[:, 0] - camera.K[0, 2]) / camera.K[0, 0],
            (pick_uv[:, 1] - camera.K[1, 2]) / camera.K[1, 1],
            np.ones(n_frames),
        ],
        axis=1,
    )
    online_xyz = apply_transform(camera.optical2world, ray * depth_used[:, None])
    online_xyz[~online] = np.nan
    online_log = frame_ns + _latency_ns(rng_online, n_frames, config.online_latency_s)

    distractors = _place_distractors(config, camera, led_uv[in_view], rng_scene)
    hard = (
        _plan_effects(config, camera, arm, trajectory, frame_t, led_world, led_uv, led_radius_px, led_visible, view)
        if config.effects.rendered
        else None
    )
    fx_columns = _effect_columns(hard, n_frames)
    second_uv, second_visible = _second_led_path(config, camera, frame_t, led_uv, led_depth)
    if second_uv is None:
        fx_columns["second_led_u"] = np.full(n_frames, np.nan)
        fx_columns["second_led_v"] = np.full(n_frames, np.nan)
        fx_columns["second_led_visible"] = np.zeros(n_frames, dtype=bool)
    else:
        fx_columns["second_led_u"] = second_uv[:, 0]
        fx_columns["second_led_v"] = second_uv[:, 1]
        fx_columns["second_led_visible"] = second_visible

    truth = pd.DataFrame(
        {
            "recording": recording,
            "frame_index": np.arange(n_frames, dtype=np.int32),
            "stamp_ns": frame_ns,
            "log_time_ns": color_log,
            **{f"joint_{i + 1}": joints_at_frames[:, i] for i in range(N_JOINTS)},
            **{f"true_joint_{i + 1}": q_true[:, i] for i in range(N_JOINTS)},
            **{f"encoder_joint_{i + 1}": q_encoder[:, i] for i in range(N_JOINTS)},
            **{name: pose[:, i] for i, name in enumerate(POSE_COLUMNS)},
            "led_world_x": led_world[:, 0],
            "led_world_y": led_world[:, 1],
            "led_world_z": led_world[:, 2],
            "led_u": led_uv[:, 0],
            "led_v": led_uv[:, 1],
            "led_depth_m": led_depth,
            "led_radius_px": led_radius_px,
            "led_visible": led_visible,
            "depth_present": depth_present,
            "depth_hole": hole,
            "joint_gap_s": gap_s,
            "rmse": rmse,
            "expected_status": status,
            "near_gate": (np.abs(rmse - allow_rmse) < NEAR_GATE_RMSE_M)
            | (np.abs(led_world[:, 0] - x_range) < NEAR_GATE_X_M),
            "segment_id": segment_id.astype(np.int64),
            "segment_kind": np.array(trajectory.kinds, dtype=object)[segment_id],
            "event": event,
            "online_x": online_xyz[:, 0],
            "online_y": online_xyz[:, 1],
            "online_z": online_xyz[:, 2],
            **fx_columns,
        }
    )
    offset_ns, tf_link2world = _calibration_truth(config, camera, arm, truth, frame_ns, joints_at_frames)
    _camera_move_truth(config, camera, truth, view)
    return SessionPlan(
        config=config,
        topics=topics,
        world_frame=params.camera.world_frame,
        optical_frame=params.camera.optical_frame,
        camera=camera,
        robot=robot,
        arm=arm,
        trajectory=trajectory,
        frame_stamp_ns=frame_ns + offset_ns,
        tf_static_link2world=tf_link2world,
        color_log_ns=color_log,
        depth_log_ns=depth_log,
        info_log_ns=info_log,
        led_uv=led_uv,
        led_depth_m=led_depth,
        led_radius_px=led_radius_px,
        led_visible=led_visible,
        depth_present=depth_present,
        depth_hole=hole,
        online=online,
        online_xyz=online_xyz,
        online_log_ns=online_log,
        joint_names=joint_names,
        joint_stamp_ns=joint_ns,
        joint_log_ns=joint_log,
        joint_position=joint_position,
        joint_velocity=joint_velocity,
        right_stamp_ns=right_ns,
        right_log_ns=right_log,
        right_position=right_position,
        right_velocity=right_velocity,
        distractors=distractors,
        truth=truth,
        hard=hard,
        second_uv=second_uv,
        second_visible=second_visible,
    )


def _second_led_path(
    config: SimConfig, camera: SimCamera, frame_t: FloatArray, led_uv: FloatArray, led_depth: FloatArray
) -> tuple[FloatArray | None, NDArray[np.bool_] | None]:
    """The other arm's LED per frame: (u, v) [F, 2] and whether it is drawn, or (None, None) without one.

    It circles the tracked LED (one turn in 2.5-4 s, either way round) at a distance that swings between
    ``second_led_distance_px`` (scaled to the image width) with a period of 3-6 s: its own path, which passes
    within tens of pixels of the tracked LED every few seconds and never moves rigidly with it. It sits at the
    tracked LED's depth (the same apparent size and brightness) and is drawn wherever it is in view, also
    where the tracked LED is hidden or out of view."""
    if not config.second_led:
        return None, None
    rng = np.random.default_rng([config.seed, 0x2ED])
    scale = config.width / 640.0
    low, high = (d * scale for d in config.second_led_distance_px)
    turn_s = rng.uniform(2.5, 4.0) * rng.choice([-1.0, 1.0])
    swing_s = rng.uniform(3.0, 6.0)
    theta0, phase = rng.uniform(0.0, 2.0 * np.pi, 2)
    distance = low + (high - low) * (0.5 - 0.5 * np.cos(2.0 * np.pi * frame_t / swing_s + phase))
    theta = theta0 + 2.0 * np.pi * frame_t / turn_s
    uv = led_uv + distance[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    m = VISIBLE_MARGIN_PX
    visible = (
        np.isfinite(uv).all(axis=1)
        & (led_depth > 0.1)
        & (uv[:, 0] >= m)
        & (uv[:, 0] <= camera.width - 1 - m)
        & (uv[:, 1] >= m)
        & (uv[:, 1] <= camera.height - 1 - m)
    )
    return uv, visible


def _table_geometry(led_world: FloatArray) -> tuple[float, float]:
    """(z, far-edge x) of the table top: 1 cm below the lowest point the LED reaches, its far edge 4 cm
    beyond the LED's median reach (so the edge runs through the part of the image the LED visits)."""
    return float(led_world[:, 2].min() - 0.01), float(np.median(led_world[:, 0]) + 0.04)


def _mirrored(points: FloatArray, table_z: float) -> FloatArray:
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 2] = 2.0 * table_z - out[..., 2]
    return out


def _sub_exposure_world(config: SimConfig, arm: PhysicalArm, trajectory: Trajectory, frame_t: FloatArray) -> FloatArray:
    """The LED in the world [F, K, 3] at K times spread over the exposure (centred on each stamp)."""
    exposure = config.effects.exposure_s
    k = BLUR_SAMPLES if exposure > 0 else 1
    offsets = ((np.arange(k) + 0.5) / k - 0.5) * exposure
    motion = config.motion
    t = (frame_t[:, None] + offsets[None, :]).reshape(-1)
    q = trajectory.servo_joints(
        t,
        servo_lag_s=motion.servo_lag_s,
        ring_hz=motion.ring_hz,
        ring_decay_s=motion.ring_decay_s,
        ring_fraction=motion.ring_fraction,
    )
    return arm.led_world(q).reshape(len(frame_t), k, 3)


def _reflection_in_view(
    config: SimConfig,
    camera: SimCamera,
    arm: PhysicalArm,
    trajectory: Trajectory,
    frame_t: FloatArray,
    led_world: FloatArray,
    view: CameraMoveView | None = None,
) -> NDArray[np.bool_]:
    """Frames whose LED reflection in the table lands in the image, on the table."""
    table_z, far_x = _table_geometry(led_world)
    uv, depth = camera.project(_seen(_mirrored(led_world, table_z), view))
    inside = camera.in_view(uv, depth, VISIBLE_MARGIN_PX + 4, (0.1, 3.0))
    on_table = np.zeros(len(uv), dtype=bool)
    cover = table_coverage(camera, table_z, far_x)
    ui = np.clip(np.nan_to_num(np.rint(uv[:, 0])).astype(int), 0, camera.width - 1)
    vi = np.clip(np.nan_to_num(np.rint(uv[:, 1])).astype(int), 0, camera.height - 1)
    on_table[inside] = cover[vi[inside], ui[inside]] > 0.99
    return inside & on_table


def _plan_effects(
    config: SimConfig,
    camera: SimCamera,
    arm: PhysicalArm,
    trajectory: Trajectory,
    frame_t: FloatArray,
    led_world: FloatArray,
    led_uv: FloatArray,
    led_radius_px: FloatArray,
    led_visible: NDArray[np.bool_],
    view: CameraMoveView | None = None,
) -> HardPlan:
    """Gain, sub-exposure positions, reflection and jaw occlusion per frame (their own random stream)."""
    fx = config.effects
    n = len(frame_t)
    rng = np.random.default_rng([config.seed, 0xEFF])
    gain = smooth_gain(frame_t, fx.exposure_gain, rng)
    sub_world = _sub_exposure_world(config, arm, trajectory, frame_t)
    k = sub_world.shape[1]
    sub_uv, _ = camera.project(_seen(sub_world, view).reshape(-1, 3))
    sub_uv = sub_uv.reshape(n, k, 2)
    # path length over the whole exposure: the K samples sit at bin centres, (K - 1) / K of it
    path = np.linalg.norm(np.diff(sub_uv, axis=1), axis=2).sum(axis=1)
    blur_px = path * (k / (k - 1)) if k > 1 else np.zeros(n)
    table_z, far_x = _table_geometry(led_world)
    reflection_uv, _ = camera.project(_seen(_mirrored(led_world, table_z), view))
    reflection_sub, _ = camera.project(_seen(_mirrored(sub_world, table_z), view).reshape(-1, 3))
    reflection_sub = reflection_sub.reshape(n, k, 2)
    if fx.reflection > 0:
        visible_reflection = _reflection_in_view(config, camera, arm, trajectory, frame_t, led_world, view)
    else:
        visible_reflection = np.zeros(n, dtype=bool)
    occluded = np.zeros(n, dtype=bool)
    angle = np.zeros(n)
    offset = np.full(n, np.inf)
    fraction = np.zeros(n)
    if fx.occlusion_fraction > 0:
        target = max(1, round(fx.occlusion_fraction * n))
        occluded = _windows(rng, led_visible, np.zeros(n, dtype=bool), target, (3, 10))
        starts = np.flatnonzero(occluded & ~np.concatenate(([False], occluded[:-1])))
        for start in starts:
            stop = start
            while stop < n and occluded[stop]:
                stop += 1
            theta, share = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(*fx.occluded_range)
            angle[start:stop] = theta  # the LED's apparent radius barely changes within a window
            offset[start:stop] = jaw_offset_for(share, float(led_radius_px[start]), theta)
        for i in np.flatnonzero(occluded):
            fraction[i] = _hidden_share(config, sub_uv[i], float(led_radius_px[i]), float(angle[i]), float(offset[i]))
    return HardPlan(
        gain=gain,
        led_sub_uv=sub_uv,
        blur_px=blur_px,
        reflection_uv=reflection_uv,
        reflection_sub_uv=reflection_sub,
        reflection_visible=visible_reflection,
        occluded=occluded,
        jaw_angle=angle,
        jaw_offset_px=offset,
        occluded_fraction=fraction,
        table_z=table_z,
        table_far_x=far_x,
    )


def _jaw_reach(config: SimConfig) -> float:
    return max(JAW_RADIUS_PX * config.width / 640.0, 8.0)


def _hidden_share(config: SimConfig, sub_uv: FloatArray, radius: float, angle: float, offset: float) -> float:
    """Share of the LED's rendered light (all channels) that the jaw covers in one frame."""
    bounds = emission_bounds(10_000, 10_000, sub_uv + 5_000.0, radius)
    assert bounds is not None
    light = led_emission_patch(bounds, sub_uv + 5_000.0, radius, 1.0).sum(axis=2)
    centre = sub_uv.mean(axis=0) + 5_000.0
    cover = jaw_cover(bounds, (float(centre[0]), float(centre[1])), angle, offset, _jaw_reach(config))
    return float((light * cover).sum() / max(light.sum(), 1e-12))


def _effect_columns(hard: HardPlan | None, n: int) -> dict[str, Any]:
    """The truth table's per-frame effect columns (neutral values for the clean scene)."""
    if hard is None:
        return {
            "exposure_gain": np.ones(n),
            "blur_px": np.zeros(n),
            "reflection_u": np.full(n, np.nan),
            "reflection_v": np.full(n, np.nan),
            "reflection_visible": np.zeros(n, dtype=bool),
            "occluded_fraction": np.zeros(n),
        }
    return {
        "exposure_gain": hard.gain,
        "blur_px": hard.blur_px,
        "reflection_u": np.where(hard.reflection_visible, hard.reflection_uv[:, 0], np.nan),
        "reflection_v": np.where(hard.reflection_visible, hard.reflection_uv[:, 1], np.nan),
        "reflection_visible": hard.reflection_visible,
        "occluded_fraction": hard.occluded_fraction,
    }


def _calibration_truth(
    config: SimConfig,
    camera: SimCamera,
    arm: PhysicalArm,
    truth: pd.DataFrame,
    sense_ns: NDArray[np.int64],
    joints_at_frames: FloatArray,
) -> tuple[int, FloatArray]:
    """Camera clock offset and /tf_static error, recorded in the truth (in place); returns both for the plan.

    Header stamps become sense time + offset; the truth's joints, gaps and statuses stay those at the sense
    time (what a pipeline that applies the offset finds). ``dh_led_world_*`` is the physical arm's DH
    (no sag, no servo wiggle) at those joints: the best a DH calibration can predict.
    """
    from pipeline.geometry.kinematics import tool2world
    from pipeline.geometry.transforms import rpy_from_matrix, transform_from_xyz_rpy

    offset_ns = round(config.camera_time_offset_s * 1e9)
    error = transform_from_xyz_rpy(np.asarray(config.tf_static_error_xyz), np.asarray(config.tf_static_error_rpy))
    tf_link2world = camera.camera_link2world @ error
    truth["stamp_ns"] = sense_ns + offset_ns
    truth["sense_stamp_ns"] = sense_ns
    truth["camera_time_offset_s"] = float(config.camera_time_offset_s)
    for prefix, pose in (("camera_link", camera.camera_link2world), ("tf_static_camera_link", tf_link2world)):
        values = np.r_[pose[:3, 3], rpy_from_matrix(pose[:3, :3])]
        for name, value in zip(("x", "y", "z", "roll", "pitch", "yaw"), values, strict=True):
            truth[f"{prefix}_{name}"] = float(value)
    dh_led = np.full((len(truth), 3), np.nan)
    ok = np.isfinite(joints_at_frames).all(axis=1)
    if ok.any():
        dh_led[ok] = tool2world(arm.robot, joints_at_frames[ok])[:, :3, 3]
    for k, axis in enumerate("xyz"):
        truth[f"dh_led_world_{axis}"] = dh_led[:, k]
    return offset_ns, tf_link2world


@dataclass(frozen=True)
class CameraMoveView:
    """A camera move as the renderer sees it: frames ``moved`` [F] are seen by the moved camera, which sees a
    world point ``p`` where the initial camera sees ``seen2world @ p`` (so one camera projects every frame).

    With camera_link2world ``C`` before the move and the step ``S`` (in camera_link), the moved camera is
    ``C S`` and ``seen2world = C S^-1 C^-1``. The room behind the arm (wall noise, the hard scene's table
    region and distractors) stays where it was in the image: only what is measured moves."""

    moved: NDArray[np.bool_]
    step: FloatArray  # S, camera_link before -> after
    seen2world: FloatArray


def _camera_move_view(config: SimConfig, camera: SimCamera, n_frames: int) -> CameraMoveView | None:
    if config.camera_move_time_s is None:
        return None
    from pipeline.geometry.transforms import invert_transform, transform_from_xyz_rpy

    step = transform_from_xyz_rpy(np.asarray(config.camera_move_xyz), np.asarray(config.camera_move_rpy))
    c = camera.camera_link2world
    moved = np.arange(n_frames) / config.camera_rate_hz >= config.camera_move_time_s
    return CameraMoveView(moved=moved, step=step, seen2world=c @ invert_transform(step) @ invert_transform(c))


def _seen(points_world: FloatArray, view: CameraMoveView | None) -> FloatArray:
    """World points [F, 3] or [F, K, 3] (one row per colour frame) where the initial camera sees them."""
    if view is None or not view.moved.any():
        return points_world
    out = np.array(points_world, dtype=np.float64, copy=True)
    m = view.seen2world
    out[view.moved] = out[view.moved] @ m[:3, :3].T + m[:3, 3]
    return out


def _camera_move_truth(config: SimConfig, camera: SimCamera, truth: pd.DataFrame, view: CameraMoveView | None) -> None:
    """The true camera pose per frame, which pose it is (0 before the move, 1 after) and the step's time and
    size, in the truth (in place)."""
    from pipeline.geometry.transforms import rpy_from_matrix

    n = len(truth)
    truth["camera_pose_index"] = np.zeros(n, dtype=np.int64) if view is None else view.moved.astype(np.int64)
    if view is None:
        truth["camera_move_time_s"] = np.nan
        truth["camera_move_m"] = 0.0
        truth["camera_move_rad"] = 0.0
        return
    after = camera.camera_link2world @ view.step
    values = np.r_[after[:3, 3], rpy_from_matrix(after[:3, :3])]
    for name, value in zip(("x", "y", "z", "roll", "pitch", "yaw"), values, strict=True):
        column = truth[f"camera_link_{name}"].to_numpy(np.float64).copy()
        column[view.moved] = float(value)
        truth[f"camera_link_{name}"] = column
    cos = np.clip((np.trace(view.step[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    truth["camera_move_time_s"] = float(config.camera_move_time_s or 0.0)
    truth["camera_move_m"] = float(np.linalg.norm(view.step[:3, 3]))
    truth["camera_move_rad"] = float(math.acos(cos))


def _place_distractors(
    config: SimConfig, camera: SimCamera, led_uv: FloatArray, rng: np.random.Generator
) -> tuple[Distractor, ...]:
    """Static dull red objects and glints, at least 30 px from every pixel the LED visits."""
    scale = config.width / 640.0
    out: list[Distractor] = []
    counts = (config.n_dull_red, config.n_glint, config.effects.n_glint_on_red)
    for kind, count in zip(DISTRACTOR_KINDS, counts, strict=True):
        for _ in range(count):
            for _attempt in range(100):
                u = rng.uniform(10, camera.width - 10)
                v = rng.uniform(10, camera.height - 10)
                if len(led_uv) == 0 or np.hypot(led_uv[:, 0] - u, led_uv[:, 1] - v).min() > 30 * scale + 10:
                    radius = rng.uniform(5, 9) * scale if kind != "glint" else rng.uniform(1.0, 1.6) * scale
                    out.append(Distractor(kind, float(u), float(v), float(max(radius, 0.8))))
                    break
    return tuple(out)


# ---------------------------------------------------------------------------------------------- rendering


class FrameRenderer:
    """Renders colour and depth frame i of a plan. Each frame has its own random stream, so a frame's
    pixels do not depend on the order frames are rendered in."""

    def __init__(self, plan: SessionPlan) -> None:
        self.plan = plan
        cfg = plan.config
        rng = np.random.default_rng([cfg.seed, 0xF1E1D])
        self._color = NoiseFields(
            color_base(cfg.width, cfg.height, cfg.color_background), cfg.color_noise_sigma, rng, dtype=np.uint8
        )
        self._room: NDArray[np.float32] | None = None
        if plan.hard is not None:
            self._room = self._hard_room(rng)
        self._depth: NoiseFields | None = None
        if cfg.depth_background == "wall":
            self._depth = NoiseFields(depth_base(cfg.width, cfg.height), 3.0 * cfg.depth_noise_m, rng, dtype=np.float32)

    def _rng(self, kind: int, index: int) -> np.random.Generator:
        return np.random.default_rng([self.plan.config.seed, kind, index])

    @property
    def room(self) -> NDArray[np.float32] | None:
        """The hard scene's static room radiance (HxWx3, 0-255 at gain 1); None for the clean scene."""
        return self._room

    def _hard_room(self, rng: np.random.Generator) -> NDArray[np.float32]:
        """The static radiance of the room (0-255 at gain 1): texture, table, distractors."""
        p, fx = self.plan, self.plan.config.effects
        assert p.hard is not None
        room = textured_room(p.camera.width, p.camera.height, p.config.color_background, fx.texture, rng)
        if fx.table_brightness > 0:
            cover = table_coverage(p.camera, p.hard.table_z, p.hard.table_far_x)[..., None]
            room = room * (1.0 - cover) + cover * (fx.table_brightness * TABLE_RGB).astype(np.float32)
        draw_scene(room, None, distractors=p.distractors)
        # Zero-mean sensor noise, added after the gain.
        self._color = NoiseFields(np.zeros_like(room), p.config.color_noise_sigma, rng, n_fields=2, dtype=np.float32)
        return room.astype(np.float32)

    def _hard_color(self, i: int) -> NDArray[np.uint8]:
        p, fx, hard = self.plan, self.plan.config.effects, self.plan.hard
        assert hard is not None and self._room is not None
        height, width = self._room.shape[:2]
        frame = self._room.copy()
        radius = float(p.led_radius_px[i])
        if hard.reflection_visible[i]:
            spread = radius * REFLECTION_SPREAD
            bounds = emission_bounds(width, height, hard.reflection_sub_uv[i], spread)
            if bounds is not None:
                u0, u1, v0, v1 = bounds
                light = led_emission_patch(bounds, hard.reflection_sub_uv[i], spread, fx.led_radiance * fx.reflection)
                frame[v0:v1, u0:u1] += light.astype(np.float32)
        if p.second_visible is not None and p.second_visible[i] and p.second_uv is not None:
            # the other arm's LED: the tracked one's emission and blur, moved to where it is
            sub = hard.led_sub_uv[i] + (p.second_uv[i] - p.led_uv[i])
            bounds = emission_bounds(width, height, sub, radius)
            if bounds is not None:
                u0, u1, v0, v1 = bounds
                frame[v0:v1, u0:u1] += led_emission_patch(bounds, sub, radius, fx.led_radiance).astype(np.float32)
        if p.led_visible[i]:
            bounds = emission_bounds(width, height, hard.led_sub_uv[i], radius)
            if bounds is not None:
                u0, u1, v0, v1 = bounds
                patch = frame[v0:v1, u0:u1].astype(np.float64)
                patch += led_emission_patch(bounds, hard.led_sub_uv[i], radius, fx.led_radiance)
                if hard.occluded[i]:
                    centre = hard.led_sub_uv[i].mean(axis=0)
                    reach = _jaw_reach(p.config)
                    jaw_bounds = _window(width, height, float(centre[0]), float(centre[1]), int(reach) + 2)
                    # the jaw may reach beyond the LED's light: cover the union of both windows
                    if jaw_bounds is not None:
                        frame[v0:v1, u0:u1] = patch.astype(np.float32)
                        u0, u1 = min(u0, jaw_bounds[0]), max(u1, jaw_bounds[1])
                        v0, v1 = min(v0, jaw_bounds[2]), max(v1, jaw_bounds[3])
                        patch = frame[v0:v1, u0:u1].astype(np.float64)
                        cover = jaw_cover(
                            (u0, u1, v0, v1),
                            (float(centre[0]), float(centre[1])),
                            float(hard.jaw_angle[i]),
                            float(hard.jaw_offset_px[i]),
                            reach,
                        )[..., None]
                        patch = patch * (1.0 - cover) + cover * JAW_RGB
                frame[v0:v1, u0:u1] = patch.astype(np.float32)
        frame *= np.float32(hard.gain[i])
        frame += self._color.next(self._rng(1, i))
        return np.clip(np.rint(frame), 0, 255).astype(np.uint8)

    def color(self, i: int) -> NDArray[np.uint8]:
        p = self.plan
        if p.hard is not None:
            return self._hard_color(i)
        frame = self._color.next(self._rng(1, i))
        uv = (float(p.led_uv[i, 0]), float(p.led_uv[i, 1])) if p.led_visible[i] else None
        if p.second_visible is not None and p.second_visible[i] and p.second_uv is not None:
            draw_scene(frame, None, distractors=p.distractors)
            second = (float(p.second_uv[i, 0]), float(p.second_uv[i, 1]))
            draw_scene(frame, second, led_radius_px=float(p.led_radius_px[i]))
            return draw_scene(frame, uv, led_radius_px=float(p.led_radius_px[i]))
        return draw_scene(frame, uv, led_radius_px=float(p.led_radius_px[i]), distractors=p.distractors)

    def depth(self, i: int) -> NDArray[np.float32]:
        p = self.plan
        rng = self._rng(2, i)
        if self._depth is not None:
            depth = self._depth.next(rng)
        else:
            depth = np.zeros((p.camera.height, p.camera.width), dtype=np.float32)
        z = float(p.led_depth_m[i])
        u, v = float(p.led_uv[i, 0]), float(p.led_uv[i, 1])
        on_image = z > 0.05 and -50 < u < p.camera.width + 50 and -50 < v < p.camera.height + 50
        if on_image:
            patch_px = max(14.0 * p.config.width / 640.0, 6.0)
            if p.second_visible is not None and p.second_visible[i] and p.second_uv is not None:
                # the other arm's gripper around its LED, at the same depth (drawn first: this arm's is nearer)
                second = (float(p.second_uv[i, 0]), float(p.second_uv[i, 1]))
                draw_depth_patch(depth, second, z, rng, patch_radius_px=patch_px, noise_m=p.config.depth_noise_m)
            draw_depth_patch(
                depth,
                (u, v),
                z,
                rng,
                patch_radius_px=patch_px,
                noise_m=p.config.depth_noise_m,
                hole=bool(p.depth_hole[i]),
                hole_radius_px=max(5.0 * p.config.width / 640.0, 4.0),
            )
        return np.maximum(depth, 0.0, out=depth)


def _color_record(plan: SessionPlan, i: int, rgb: NDArray[np.uint8]) -> Record:
    cfg = plan.config
    header = Header(int(plan.frame_stamp_ns[i]), plan.optical_frame, seq=i)
    if cfg.color_encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return CompressedImageRecord(header, JPEG_FORMAT, buf.reshape(-1))
    data = rgb if cfg.color_encoding == "rgb8" else rgb[..., ::-1]
    h, w = rgb.shape[:2]
    return ImageRecord(header, h, w, cfg.color_encoding, 3 * w, np.ascontiguousarray(data).reshape(-1))


def _depth_record(plan: SessionPlan, i: int, depth_m: NDArray[np.float32]) -> Record:
    header = Header(int(plan.frame_stamp_ns[i]), plan.optical_frame, seq=i)
    h, w = depth_m.shape
    if plan.config.depth_encoding == "16UC1":
        mm = np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype("<u2")
        return ImageRecord(header, h, w, "16UC1", 2 * w, mm.reshape(-1).view(np.uint8))
    return ImageRecord(header, h, w, "32FC1", 4 * w, depth_m.astype("<f4").reshape(-1).view(np.uint8))


def _camera_info_record(plan: SessionPlan, i: int) -> CameraInfoRecord:
    cam = plan.camera
    return CameraInfoRecord(
        header=Header(int(plan.frame_stamp_ns[i]), plan.optical_frame, seq=i),
        height=cam.height,
        width=cam.width,
        distortion_model="plumb_bob",
        d=np.asarray(cam.D, dtype=np.float64),
        k=cam.K.reshape(-1).copy(),
        r=np.eye(3).reshape(-1),
        p=cam.P.reshape(-1).copy(),
    )


def _quaternion_xyzw(rotation: FloatArray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


def _tf_static_record(plan: SessionPlan) -> TFMessageRecord:
    stamp = plan.tf_stamp_ns
    link2world = plan.camera.camera_link2world if plan.tf_static_link2world is None else plan.tf_static_link2world
    return TFMessageRecord(
        (
            TransformRecord(
                Header(stamp, plan.world_frame),
                CAMERA_LINK_FRAME,
                tuple(float(v) for v in link2world[:3, 3]),  # type: ignore[arg-type]
                _quaternion_xyzw(link2world[:3, :3]),
            ),
            TransformRecord(
                Header(stamp, CAMERA_LINK_FRAME),
                plan.optical_frame,
                (0.0, 0.0, 0.0),
                _quaternion_xyzw(OPTICAL2LINK_ROTATION),
            ),
        )
    )


def _schedule(plan: SessionPlan) -> list[tuple[int, int, str, int]]:
    """(log_time_ns, tie-break, kind, index) for every message, in log-time order."""
    entries: list[tuple[int, int, str, int]] = []
    tie = 0

    def add(log_ns: NDArray[np.int64], kind: str, mask: NDArray[np.bool_] | None = None) -> None:
        nonlocal tie
        for i in np.flatnonzero(mask) if mask is not None else range(len(log_ns)):
            entries.append((int(log_ns[i]), tie, kind, int(i)))
            tie += 1

    if plan.config.write_tf_static:
        entries.append((plan.tf_stamp_ns + 500_000, -1, "tf_static", 0))
    add(plan.joint_log_ns, "joints")
    add(plan.right_log_ns, "right")
    add(plan.color_log_ns, "color")
    add(plan.depth_log_ns, "depth", plan.depth_present)
    add(plan.info_log_ns, "camera_info")
    add(plan.online_log_ns, "online", plan.online)
    entries.sort()
    return entries


def topic_types(plan: SessionPlan) -> list[tuple[str, str]]:
    """(topic, msgtype) in the fixed order writers register them."""
    t = plan.topics
    color_type = "sensor_msgs/msg/CompressedImage" if plan.config.color_encoding == "jpeg" else "sensor_msgs/msg/Image"
    out = []
    if plan.config.write_tf_static:
        out.append((t.tf_static, "tf2_msgs/msg/TFMessage"))
    out += [
        (t.joint_states, "sensor_msgs/msg/JointState"),
        (t.color, color_type),
        (t.depth, "sensor_msgs/msg/Image"),
        (t.camera_info, "sensor_msgs/msg/CameraInfo"),
        (t.deprojected, "geometry_msgs/msg/PointStamped"),
    ]
    if len(plan.right_stamp_ns):
        out.append((t.right_joint_states, "sensor_msgs/msg/JointState"))
    return out


def iter_messages(plan: SessionPlan) -> Iterator[tuple[str, int, Record]]:
    """(topic, log_time_ns, record) for the whole session, in log-time order, rendering frames lazily."""
    renderer = FrameRenderer(plan)
    t = plan.topics
    empty = np.zeros(0)
    for log_ns, _tie, kind, i in _schedule(plan):
        if kind == "joints":
            header = Header(int(plan.joint_stamp_ns[i]), "", seq=i)
            record: Record = JointStateRecord(
                header, plan.joint_names, plan.joint_position[i], plan.joint_velocity[i], empty
            )
            yield t.joint_states, log_ns, record
        elif kind == "right":
            header = Header(int(plan.right_stamp_ns[i]), "", seq=i)
            record = JointStateRecord(header, plan.joint_names, plan.right_position[i], plan.right_velocity[i], empty)
            yield t.right_joint_states, log_ns, record
        elif kind == "color":
            yield t.color, log_ns, _color_record(plan, i, renderer.color(i))
        elif kind == "depth":
            yield t.depth, log_ns, _depth_record(plan, i, renderer.depth(i))
        elif kind == "camera_info":
            yield t.camera_info, log_ns, _camera_info_record(plan, i)
        elif kind == "online":
            x, y, z = (float(c) for c in plan.online_xyz[i])
            record = PointStampedRecord(Header(int(plan.frame_stamp_ns[i]), plan.world_frame, seq=i), x, y, z)
            yield t.deprojected, log_ns, record
        elif kind == "tf_static":
            yield t.tf_static, log_ns, _tf_static_record(plan)


# ---------------------------------------------------------------------------------------------- output


def recording_stem(out: Path) -> str:
    return out.name if out.suffix not in (".mcap", ".bag") else out.stem


def truth_path_for(out: str | Path) -> Path:
    """``<stem>.truth.parquet`` beside the recording (file or rosbag2 directory)."""
    out = Path(out)
    return out.parent / f"{recording_stem(out)}.truth.parquet"


def _check_out_path(out: Path, fmt: str) -> None:
    suffix = {"mcap": ".mcap", "mcap-ros1": ".mcap", "bag": ".bag"}.get(fmt)
    if suffix and out.suffix != suffix:
        raise ConfigError(f"a {fmt} recording needs a '{suffix}' file name", path=out)
    if not FORMAT_IS_FILE[fmt]:
        if out.suffix in (".mcap", ".bag", ".db3"):
            raise ConfigError(f"a {fmt} recording is a directory: drop the '{out.suffix}' suffix", path=out)
        if out.exists() and not (out / "metadata.yaml").exists():
            raise ConfigError("exists and is not a rosbag2 directory; not overwriting", path=out)
    elif out.is_dir():
        raise ConfigError("is a directory", path=out)


def simulate_session(out: str | Path, config: SimConfig) -> SimResult:
    """Write a synthetic session to ``out`` (atomically) and its truth to ``<stem>.truth.parquet`` beside it."""
    out = Path(out)
    _check_out_path(out, config.fmt)
    check_writable_beside(out)
    plan = plan_session(config, recording=recording_stem(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        staged = tmp_dir / out.name
        writer = open_writer(config.fmt, staged, compression=config.compression, bag_compression=config.bag_compression)
        try:
            for topic, msgtype in topic_types(plan):
                writer.add_topic(topic, msgtype)
            for topic, log_ns, record in iter_messages(plan):
                writer.write(topic, log_ns, record)
        finally:
            writer.close()
        _fsync_tree(staged)
        if out.is_dir():  # an older rosbag2 directory: move it aside, then swap
            old = tmp_dir / f"{out.name}.old"
            os.replace(out, old)
        os.replace(staged, out)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    truth = truth_path_for(out)
    write_parquet(plan.truth, truth, "truth")
    return SimResult(recording=out, truth=truth, n_frames=plan.n_frames)


def _fsync_tree(path: Path) -> None:
    files = [path] if path.is_file() else [p for p in sorted(path.rglob("*")) if p.is_file()]
    for f in files:
        with open(f, "rb+") as fh:
            os.fsync(fh.fileno())
