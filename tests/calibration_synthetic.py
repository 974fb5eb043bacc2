"""Calibration observations straight from the simulator's motion and kinematics (no rendering).

For tests and bench/bench_calibrate.py: a physical arm (nominal or perturbed DH), a true camera pose, a
/tf_static that differs from it, a camera clock offset (header stamp = sense time + offset), encoder
joint samples, depth-camera noise on the LED in the optical frame and a share of wrong detections. The
truth returned beside the observations is what a calibration should recover.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from pipeline.calibration.fit import (
    CalibrateParams,
    Calibration,
    RecordingObservations,
    frame_masks,
    joints_at_stamps,
)
from pipeline.geometry.kinematics import tool2world
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import FloatArray, apply_transform, invert_transform, transform_from_xyz_rpy
from pipeline.simulate.camera import SimCamera, d435_camera
from pipeline.simulate.motion import ArmErrors, MotionConfig, PhysicalArm, perturbed_robot, plan_trajectory, quantise

CAMERA_XYZ = (0.0, 0.018, 0.435)
CAMERA_RPY = (0.0, 0.52, 0.0)
# No servo wiggle, ringing or lag: what the encoders report is what the arm does (a DH model's world).
CLEAN_MOTION = MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0, pool_size=20000)


@dataclass(frozen=True)
class SyntheticSession:
    observations: RecordingObservations
    physical: Robot
    camera_link2world_true: FloatArray = field(repr=False)
    time_offset_s: float = 0.0
    led_optical_true: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    outlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    encoder_at_sense: FloatArray = field(default_factory=lambda: np.zeros((0, 6)), repr=False)  # unquantised


def synthetic_session(
    robot: Robot,
    *,
    recording: str = "sim",
    seed: int = 0,
    duration_s: float = 60.0,
    arm_errors: ArmErrors | None = None,
    arm_seed: int = 3,
    sag_rad_per_m: tuple[float, ...] = (0.0,) * 6,
    time_offset_s: float = 0.030,
    tf_error_xyz_m: tuple[float, float, float] = (0.003, -0.002, 0.003),
    tf_error_rpy_rad: tuple[float, float, float] = (0.004, -0.006, 0.005),
    outlier_fraction: float = 0.0,
    noise_optical_m: tuple[float, float, float] = (0.0003, 0.0003, 0.001),
    motion: MotionConfig = CLEAN_MOTION,
    camera_rate_hz: float = 30.0,
    joint_rate_hz: float = 50.0,
) -> SyntheticSession:
    """One simulated recording's observations. ``arm_errors=None``: the arm is exactly nominal."""
    rng = np.random.default_rng([seed, 0xCA1])
    physical = (
        robot if arm_errors is None else perturbed_robot(robot, arm_errors, np.random.default_rng([arm_seed, 0xA53]))
    )
    arm = PhysicalArm(physical, np.asarray(sag_rad_per_m, dtype=np.float64))
    camera: SimCamera = d435_camera(640, 480, CAMERA_XYZ, CAMERA_RPY)
    lead = 0.3
    trajectory = plan_trajectory(arm, camera, duration_s + 2 * lead, motion, rng, start_s=-lead)
    n = int(duration_s * camera_rate_hz)
    sense_s = np.arange(n) / camera_rate_hz + np.clip(rng.normal(0, 0.0015, n), -0.004, 0.004)
    m = int((duration_s + 2 * lead) * joint_rate_hz)
    joint_s = -lead + np.arange(m) / joint_rate_hz + np.clip(rng.normal(0, 0.0003, m), -0.001, 0.001)
    q_true = trajectory.servo_joints(
        sense_s,
        servo_lag_s=motion.servo_lag_s,
        ring_hz=motion.ring_hz,
        ring_decay_s=motion.ring_decay_s,
        ring_fraction=motion.ring_fraction,
    )
    led_world = arm.led_world(q_true)
    uv, depth = camera.project(led_world)
    visible = camera.in_view(uv, depth, 8.0, (0.1, 3.0))
    led_opt_true = apply_transform(camera.world2optical, led_world)
    measured = led_opt_true + rng.normal(0.0, 1.0, (n, 3)) * np.asarray(noise_optical_m)
    outlier = rng.random(n) < outlier_fraction
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    measured[outlier] += direction[outlier] * rng.uniform(0.02, 0.2, (n, 1))[outlier]
    tf_link2world = camera.camera_link2world @ transform_from_xyz_rpy(tf_error_xyz_m, tf_error_rpy_rad)
    tf_optical2world = tf_link2world @ (invert_transform(camera.camera_link2world) @ camera.optical2world)
    led_world_pipeline = apply_transform(tf_optical2world, measured)
    led_world_pipeline[~visible] = np.nan
    q_cmd, _ = trajectory.commanded(joint_s)
    start_ns = 1_763_348_500_000_000_000
    obs = RecordingObservations(
        recording=recording,
        frame_stamp_ns=start_ns + np.round((sense_s + time_offset_s) * 1e9).astype(np.int64),
        led_world_m=led_world_pipeline,
        optical2world=tf_optical2world,
        joint_stamp_ns=start_ns + np.round(joint_s * 1e9).astype(np.int64),
        joints=quantise(q_cmd, 2.0 * np.pi / 4096.0),
        trajectory_id=trajectory.segment_index(sense_s).astype(np.int64),
    )
    return SyntheticSession(
        observations=obs,
        physical=physical,
        camera_link2world_true=camera.camera_link2world,
        time_offset_s=time_offset_s,
        led_optical_true=led_opt_true,
        outlier=outlier & visible,
        encoder_at_sense=trajectory.commanded(sense_s)[0],
    )


def scaled_errors(scale: float) -> ArmErrors:
    """The simulator's default arm errors times ``scale`` (1.0: about 15-25 mm nominal RMSE)."""
    base = ArmErrors()
    return dataclasses.replace(base, **{f.name: getattr(base, f.name) * scale for f in dataclasses.fields(base)})


def holdout_truth_errors_mm(
    cal: Calibration, sessions: list[SyntheticSession], params: CalibrateParams | None = None
) -> np.ndarray:
    """|calibrated prediction - true LED| (mm), camera frame, on held-out frames that are not outliers."""
    masks = holdout_masks([s.observations for s in sessions], params)
    out = []
    for s, mask in zip(sessions, masks, strict=True):
        o = s.observations
        pred = led_in_camera(cal, o.recording, o.frame_stamp_ns, o.joint_stamp_ns, o.joints)
        keep = mask & ~s.outlier
        out.append(np.linalg.norm(pred[keep] - s.led_optical_true[keep], axis=1) * 1000.0)
    return np.concatenate(out)


def nominal_truth_errors_mm(robot: Robot, sessions: list[SyntheticSession]) -> np.ndarray:
    """|nominal FK at the header stamp through /tf_static - true LED| (mm): the uncalibrated figure."""
    out = []
    for s in sessions:
        o = s.observations
        q = joints_at_stamps(o.frame_stamp_ns, o.joint_stamp_ns, o.joints)
        ok = np.isfinite(o.led_world_m).all(axis=1) & np.isfinite(q).all(axis=1)
        led_w = tool2world(robot, q[ok])[:, :3, 3]
        pred = apply_transform(invert_transform(o.optical2world), led_w)
        out.append(np.linalg.norm(pred - s.led_optical_true[ok], axis=1) * 1000.0)
    return np.concatenate(out)


def holdout_masks(observations: list[RecordingObservations], params: CalibrateParams | None = None) -> list[np.ndarray]:
    """Per recording, the usable frames of held-out trajectories (never fitted; scored after)."""
    usable, holdout, _ = frame_masks(tuple(observations), params or CalibrateParams())
    return [u & h for u, h in zip(usable, holdout, strict=True)]


def led_in_camera(
    cal: Calibration,
    recording: str,
    frame_stamp_ns: np.ndarray,
    joint_stamp_ns: np.ndarray,
    joints: np.ndarray,
) -> FloatArray:
    """The calibrated model's LED [N, 3] in the calibrated optical frame: FK of the calibrated arm at the
    joints of ``stamp - offset`` through the calibrated camera pose (what the hold-out figures score)."""
    q = joints_at_stamps(frame_stamp_ns, joint_stamp_ns, joints, float(cal.camera_time_offset_s.get(recording, 0.0)))
    led_w = np.full((len(q), 3), np.nan)
    ok = np.isfinite(q).all(axis=1)
    if ok.any():
        led_w[ok] = tool2world(cal.robot, q[ok])[:, :3, 3]
    w2o = invert_transform(cal.optical2world)
    return led_w @ w2o[:3, :3].T + w2o[:3, 3]
