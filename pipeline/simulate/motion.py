"""How the simulated arm moves: the physical arm vs its nominal DH, waypoints in view, min-jerk moves.

The *commanded* trajectory is what the servos are told and what the encoders report (quantised). The
*physical* joints add what the encoders do not see: a per-dwell servo wiggle, a short ringing after each
move and a small servo lag. The LED the camera sees is the physical arm's FK of the physical joints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry.kinematics import link_transforms, tool2world
from pipeline.geometry.robot import JointSpec, Robot
from pipeline.geometry.transforms import FloatArray, transform_from_xyz_rpy
from pipeline.simulate.camera import SimCamera

SEGMENT_KINDS = ("dwell", "move")


@dataclass(frozen=True)
class ArmErrors:
    """Standard deviations of the physical arm's deviations from its nominal description."""

    joint_offset_rad: float = 0.012
    link_length_m: float = 0.004
    link_twist_rad: float = 0.003
    tool_m: float = 0.004
    base_m: float = 0.003


def perturbed_robot(robot: Robot, errors: ArmErrors, rng: np.random.Generator) -> Robot:
    """The "physical" arm: the nominal robot with every DH parameter, the tool and the base a little off."""
    joints: list[JointSpec] = []
    for spec in robot.joints:
        da, dd = rng.normal(0.0, errors.link_length_m, 2)
        joints.append(
            dataclasses.replace(
                spec,
                a=spec.a + float(da),
                d=spec.d + float(dd),
                alpha=spec.alpha + float(rng.normal(0.0, errors.link_twist_rad)),
                offset=spec.offset + float(rng.normal(0.0, errors.joint_offset_rad)),
            )
        )
    tool = robot.tool2flange.copy()
    tool[:3, 3] += rng.normal(0.0, errors.tool_m, 3)
    base = robot.base2world @ transform_from_xyz_rpy(rng.normal(0.0, errors.base_m, 3), [0.0, 0.0, 0.0])
    return dataclasses.replace(robot, joints=tuple(joints), tool2flange=tool, base2world=base, source=None)


def joint_frames(robot: Robot, q: FloatArray) -> FloatArray:
    """World transforms [N, 6, 4, 4] of each joint's frame (its z axis is the joint axis)."""
    links = link_transforms(robot.dh_table(), q)
    out = np.empty_like(links)
    acc = np.broadcast_to(robot.base2world, (q.shape[0], 4, 4))
    for i in range(links.shape[1]):
        acc = acc @ links[:, i]
        out[:, i] = acc
    return out


def gravity_sag(robot: Robot, q: FloatArray, compliance_rad_per_m: FloatArray) -> FloatArray:
    """Joint deflections [N, 6] under the payload's weight: servo compliance times the gravity torque.

    The torque about joint j of a weight at the LED is proportional to ``(z_j x (p_led - p_j)) . up``;
    deflecting by ``-c_j`` times it always lowers the LED, more so when the arm reaches out.
    """
    frames = joint_frames(robot, q)
    led = (frames[:, -1] @ robot.tool2flange)[:, :3, 3]
    axis, origin = frames[:, :, :3, 2], frames[:, :, :3, 3]
    lever = led[:, None, :] - origin
    torque = axis[..., 0] * lever[..., 1] - axis[..., 1] * lever[..., 0]
    return -np.asarray(compliance_rad_per_m)[None, :] * torque


@dataclass(frozen=True)
class PhysicalArm:
    """The real arm: a perturbed DH description plus gravity sag at the joints (neither is in the encoders)."""

    robot: Robot
    sag_rad_per_m: FloatArray = field(repr=False)

    def true_joints(self, q_servo: FloatArray) -> FloatArray:
        """Joint angles [N, 6] after sag, from where the servos hold them."""
        q_servo = np.atleast_2d(q_servo)
        return q_servo + gravity_sag(self.robot, q_servo, self.sag_rad_per_m)

    def led_world(self, q_servo: FloatArray) -> FloatArray:
        """LED positions [N, 3] in the world."""
        return tool2world(self.robot, self.true_joints(q_servo))[:, :3, 3]


def min_jerk(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Quintic blend 10s^3 - 15s^4 + 6s^5 and its derivative d/ds, for s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s), 30.0 * s * s * (1.0 - s) ** 2


@dataclass(frozen=True)
class Trajectory:
    """Piecewise dwell / min-jerk move trajectory. Segment i spans [start_s[i], start_s[i+1])."""

    start_s: FloatArray  # [S + 1] segment boundaries, seconds from the session start
    kinds: tuple[str, ...]  # [S]
    q_from: FloatArray = field(repr=False)  # [S, 6] commanded joints at each segment's start
    q_to: FloatArray = field(repr=False)  # [S, 6] ... and end (equal for dwells)
    wiggle_from: FloatArray = field(repr=False)  # [S, 6] unreported servo wiggle at the start
    wiggle_to: FloatArray = field(repr=False)  # [S, 6] ... and end

    @property
    def n_segments(self) -> int:
        return len(self.kinds)

    def segment_index(self, t_s: FloatArray) -> np.ndarray:
        idx = np.searchsorted(self.start_s, t_s, side="right") - 1
        return np.clip(idx, 0, self.n_segments - 1)

    def _blend(self, t_s: FloatArray) -> tuple[np.ndarray, FloatArray, FloatArray]:
        idx = self.segment_index(t_s)
        t0, t1 = self.start_s[idx], self.start_s[idx + 1]
        s = (t_s - t0) / np.maximum(t1 - t0, 1e-9)
        blend, dblend = min_jerk(s)
        is_move = np.array([k == "move" for k in self.kinds])[idx]
        blend = np.where(is_move, blend, 0.0)
        dblend = np.where(is_move, dblend / np.maximum(t1 - t0, 1e-9), 0.0)
        return idx, blend, dblend

    def commanded(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Commanded joints [N, 6] (rad) and velocities [N, 6] (rad/s) at times [N] (s)."""
        t_s = np.asarray(t_s, dtype=np.float64)
        idx, blend, dblend = self._blend(t_s)
        dq = self.q_to[idx] - self.q_from[idx]
        return self.q_from[idx] + blend[:, None] * dq, dblend[:, None] * dq

    def servo_joints(
        self, t_s: FloatArray, *, servo_lag_s: float, ring_hz: float, ring_decay_s: float, ring_fraction: float
    ) -> FloatArray:
        """Where the servos hold the joints [N, 6]: commanded (lagged) + wiggle + damped ringing after moves."""
        t_s = np.asarray(t_s, dtype=np.float64)
        q, _ = self.commanded(t_s - servo_lag_s)
        idx, blend, _ = self._blend(t_s)
        wiggle = self.wiggle_from[idx] + blend[:, None] * (self.wiggle_to[idx] - self.wiggle_from[idx])
        # Ringing: after a move ends, the joints overshoot by a fraction of the move and settle.
        prev = np.maximum(idx - 1, 0)
        after_move = (idx > 0) & (np.array([k == "move" for k in self.kinds])[prev])
        tau = t_s - self.start_s[idx]
        ring = ring_fraction * np.exp(-tau / ring_decay_s) * np.sin(2.0 * np.pi * ring_hz * tau)
        ring_dq = self.q_to[prev] - self.q_from[prev]
        ringing = np.where(after_move[:, None], ring[:, None] * ring_dq, 0.0)
        return q + wiggle + ringing


@dataclass(frozen=True)
class MotionConfig:
    """How the arm is jogged: dwell times, peak joint speed, wiggle and servo behaviour."""

    dwell_s: tuple[float, float] = (0.5, 2.0)
    peak_speed_rad_s: tuple[float, float] = (0.7, 1.2)
    min_move_s: float = 0.4
    step_rad: tuple[float, float] = (0.25, 1.2)  # joint-space distance (max over joints) between waypoints
    wiggle_rad: float = 0.015
    servo_lag_s: float = 0.004
    ring_hz: float = 4.0
    ring_decay_s: float = 0.12
    ring_fraction: float = 0.012
    margin_fraction: float = 0.047  # keep the LED this share of the image width from the border (30 px at 640)
    depth_range_m: tuple[float, float] = (0.25, 0.9)
    limit_fraction: float = 0.9  # sample within this central share of each joint's range
    pool_size: int = 60000


def led_in_view(
    arm: PhysicalArm, camera: SimCamera, q: FloatArray, margin_px: float, depth_range_m: tuple[float, float]
) -> np.ndarray:
    """Boolean [N]: the physical LED for servo joints q [N, 6] is in view with ``margin_px``."""
    led = arm.led_world(q)
    uv, depth = camera.project(led)
    return camera.in_view(uv, depth, margin_px, depth_range_m)


def _margin_px(config: MotionConfig, camera: SimCamera) -> float:
    return max(10.0, config.margin_fraction * camera.width)


def waypoint_pool(arm: PhysicalArm, camera: SimCamera, config: MotionConfig, rng: np.random.Generator) -> FloatArray:
    """Random joint configurations within limits whose LED is in view with a margin: [P, 6]."""
    mid = (arm.robot.lower + arm.robot.upper) / 2.0
    half = (arm.robot.upper - arm.robot.lower) / 2.0 * config.limit_fraction
    q = rng.uniform(mid - half, mid + half, size=(config.pool_size, len(mid)))
    ok = led_in_view(arm, camera, q, 1.3 * _margin_px(config, camera), config.depth_range_m)
    pool = q[ok]
    if len(pool) < 8:
        from pipeline.errors import ConfigError

        raise ConfigError(
            f"only {len(pool)} of {config.pool_size} random arm poses put the LED in the camera's view: "
            "check the camera pose and the robot description"
        )
    return pool


def plan_trajectory(
    arm: PhysicalArm,
    camera: SimCamera,
    duration_s: float,
    config: MotionConfig,
    rng: np.random.Generator,
    *,
    start_s: float = 0.0,
) -> Trajectory:
    """Dwell at random in-view waypoints and move between them so the LED stays in view on the way."""
    pool = waypoint_pool(arm, camera, config, rng)
    n_path = 9
    s_path = min_jerk(np.linspace(0.0, 1.0, n_path)[1:-1])[0]
    q = pool[rng.integers(len(pool))]
    t = start_s
    bounds = [t]
    kinds: list[str] = []
    q_from: list[FloatArray] = []
    q_to: list[FloatArray] = []
    wiggles: list[FloatArray] = []
    wiggle = rng.normal(0.0, config.wiggle_rad, q.shape)
    while t < start_s + duration_s:
        dwell = rng.uniform(*config.dwell_s)
        kinds.append("dwell")
        q_from.append(q)
        q_to.append(q)
        wiggles.append(np.stack([wiggle, wiggle]))
        t += dwell
        bounds.append(t)
        if t >= start_s + duration_s:
            break
        # Next waypoint: a pool pose at a moderate joint distance whose straight joint path stays in view.
        dist = np.abs(pool - q).max(axis=1)
        cand = pool[(dist >= config.step_rad[0]) & (dist <= config.step_rad[1])]
        if len(cand) > 400:
            cand = cand[rng.choice(len(cand), 400, replace=False)]
        if len(cand):
            path = q[None, None, :] + s_path[None, :, None] * (cand - q)[:, None, :]
            margin = _margin_px(config, camera)
            ok = led_in_view(arm, camera, path.reshape(-1, q.shape[0]), margin, config.depth_range_m)
            ok = ok.reshape(len(cand), -1).all(axis=1)
            cand = cand[ok] if ok.any() else cand
        else:
            cand = pool[np.argsort(dist)[1:20]]
        q_next = cand[rng.integers(len(cand))]
        speed = rng.uniform(*config.peak_speed_rad_s)
        move_s = max(config.min_move_s, 1.875 * float(np.abs(q_next - q).max()) / speed)
        wiggle_next = rng.normal(0.0, config.wiggle_rad, q.shape)
        kinds.append("move")
        q_from.append(q)
        q_to.append(q_next)
        wiggles.append(np.stack([wiggle, wiggle_next]))
        t += move_s
        bounds.append(t)
        q, wiggle = q_next, wiggle_next
    w = np.array(wiggles)
    return Trajectory(
        start_s=np.array(bounds),
        kinds=tuple(kinds),
        q_from=np.array(q_from),
        q_to=np.array(q_to),
        wiggle_from=w[:, 0],
        wiggle_to=w[:, 1],
    )


def wander_trajectory(
    robot: Robot, duration_s: float, rng: np.random.Generator, *, start_s: float = 0.0, speed_rad_s: float = 0.5
) -> Trajectory:
    """A slow random dwell/move trajectory within limits, for an arm that is not watched (the right arm)."""
    mid = (robot.lower + robot.upper) / 2.0
    half = (robot.upper - robot.lower) / 2.0 * 0.5
    q = rng.uniform(mid - half, mid + half)
    t, bounds, kinds, q_from, q_to = start_s, [start_s], [], [], []
    while t < start_s + duration_s:
        kinds.append("dwell")
        q_from.append(q)
        q_to.append(q)
        t += rng.uniform(1.0, 3.0)
        bounds.append(t)
        q_next = np.clip(q + rng.uniform(-0.5, 0.5, q.shape), mid - half, mid + half)
        kinds.append("move")
        q_from.append(q)
        q_to.append(q_next)
        t += max(0.5, 1.875 * float(np.abs(q_next - q).max()) / speed_rad_s)
        bounds.append(t)
        q = q_next
    zeros = np.zeros((len(kinds), len(mid)))
    return Trajectory(np.array(bounds), tuple(kinds), np.array(q_from), np.array(q_to), zeros, zeros)


def quantise(q: FloatArray, resolution_rad: float) -> FloatArray:
    """Encoder reading: joints rounded to the encoder's resolution (0 = exact)."""
    if resolution_rad <= 0:
        return q
    return np.round(q / resolution_rad) * resolution_rad
