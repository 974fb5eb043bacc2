"""Recordings drawn by an independent renderer, for red-teaming the detector and the whole command.

Nothing here uses ``pipeline.simulate`` (its renderer, camera, motion or writers): the frames are drawn
from scratch, the way a RealSense D435 colour camera would see a red LED on a desktop arm in a lit room,
so a detector tuned to the simulator's look is measured against something it has not seen. Only the
arm's forward kinematics (``pipeline.geometry``) and the message builder of ``tests/recording_writers.py``
(rosbags message types) are shared with the product.

What a frame holds (linear radiance, then the camera):

* a lit room: a textured wooden table (the plane z = 0) and an off-white wall behind the arm, a ceiling
  lamp's bright patch on the wall, a poster with an orange-red block; a red cup with a specular streak
  (a white glint on a red object: the classic false LED), an orange cable on the table, a small metal
  part with a white glint, each placed by image fraction so they are in view at every resolution;
* the arm: its links as shaded capsules from the forward kinematics, drawn far to near (painter's order,
  colour and depth alike), so links in front of the LED hide it (``occluded_fraction``); now and then a
  moving white glint on a link;
* the LED: a saturated core (white to pink: red clips first) inside a wide red halo, integrated over the
  exposure along its image path (motion blur), dimmed by the links in front of it;
* the camera: auto-exposure (a slowly varying gain, with one step; exposure time follows it), defocus
  (Gaussian blur of the radiance before clipping), vignetting, an RGGB Bayer mosaic with shot and read
  noise, 12-bit clipping, demosaicing, sRGB-like gamma to 8 bits; rgb8, bgr8 or JPEG CompressedImage;
* depth: 16UC1 millimetres aligned to colour (same intrinsics), noise growing with the square of range
  (independent and spatially correlated parts), holes (zeros) in bands at depth edges and as speckle;
  now and then a whole depth frame missing;
* joint states at 125 Hz (six joints and a gripper, shuffled order, encoder noise), optionally with a
  gap; camera_info with plumb_bob distortion; /tf_static world -> camera_link -> optical frame (or none:
  the pose is then in the params).

Truth per colour frame (``FrameTruth`` columns): the LED's pixel and its point in the optical frame at
the header stamp (mid-exposure), whether it is in view, the share of its light hidden by links, the depth
window's valid share at the true pixel, the joints, the joint gap, and ``expected_accepted``; frames whose
acceptance is a judgement call (a sliver occluded, depth near the product's threshold) are ``ambiguous``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from scipy.spatial.transform import Rotation

from pipeline.geometry.kinematics import link_transforms
from pipeline.geometry.robot import Robot, load_robot
from pipeline.geometry.transforms import (
    apply_transform,
    invert_transform,
    optical2link_transform,
    transform_from_xyz_rpy,
)
from tests.recording_writers import Builder, Event

REPO = Path(__file__).resolve().parents[1]
ROBOT_FILE = REPO / "robots" / "hex7bot_left.yaml"
START_NS = 1_766_000_000_000_000_000
TOPICS = {
    "joint_states": "/left_arm/joint_states",
    "color": "/camera/color/image_raw",
    "compressed": "/camera/color/image_raw/compressed",
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "camera_info": "/camera/color/camera_info",
    "tf_static": "/tf_static",
}
MESSAGE_JOINTS = ("joint_4", "gripper", "joint_1", "joint_6", "joint_2", "joint_5", "joint_3")
OPTICAL_FRAME = "camera_color_optical_frame"
# the product's depth window (params depth.window_px, min_valid_fraction): the truth of "valid depth"
DEPTH_HALF_PX = 3
DEPTH_MIN_VALID = 0.3
# below this share of the LED's white core hidden the LED counts as clear; above HIDDEN it is gone
CLEAR_OCCLUSION = 0.02
HIDDEN_OCCLUSION = 0.9
# up to this share hidden, accepting the frame is a judgement call (left out of precision and recall); beyond
# it the frame should not be accepted (its position is biased by a pixel and more)
HALF_OCCLUSION = 0.5
# an accepted frame whose LED pixel is farther than this from the true LED is on something else
OFF_LED_PX = 5.0


@dataclass(frozen=True)
class ForeignScene:
    """One session's rig, look and defects. Intrinsics as a D435 colour stream reports them at that size."""

    name: str
    width: int = 848
    height: int = 480
    fx: float = 608.0
    fy: float = 607.5
    cx: float = 425.3
    cy: float = 242.1
    distortion: tuple[float, float, float, float, float] = (0.03, -0.05, 0.0005, -0.0004, 0.0)
    encoding: str = "rgb8"  # rgb8 | bgr8 | jpeg
    jpeg_quality: int = 85
    fmt: str = "mcap-ros2"  # mcap-ros2 | rosbag2-sqlite3 | ros1-bag
    duration_s: float = 6.0
    seed: int = 1
    tf_static: bool = True
    # camera_link in the world: in front of the arm, looking back at it and down
    camera_xyz: tuple[float, float, float] = (0.60, 0.24, 0.40)
    camera_rpy: tuple[float, float, float] = (0.0, 0.40, math.pi - 0.08)
    room_light: float = 1.0  # scales the room's radiance (the LED is as bright whatever the room)
    arm_albedo: float = 0.09  # dark anodised links; 0.5: a white plastic arm
    led_core_sigma_m: float = 0.0008  # the core's Gaussian sigma in metres at the LED (it clips over ~2.5 sigma)
    defocus_sigma_px: float = 0.8
    exposure_step_at_s: float = 3.0  # auto-exposure steps once (the room darkens or brightens)
    joint_gap_at_s: float | None = None  # joint_states missing for JOINT_GAP_S from here
    depth_drop_fraction: float = 0.03  # depth frames never written
    out_of_view_waypoints: int = 2  # waypoints with the LED outside the image (the 2nd, then every 4th)
    hidden_waypoint: bool = True  # one waypoint with the LED behind a link (occluded on the way there)
    led_lit: bool = True  # False: the LED is off (a session recorded with it unplugged): nothing to accept


JOINT_GAP_S = 0.35
SCENES: dict[str, ForeignScene] = {
    s.name: s
    for s in (
        ForeignScene("d435_848_rgb8", seed=11, duration_s=8.0, joint_gap_at_s=4.0),
        ForeignScene(
            "d435_1280_bgr8",
            width=1280,
            height=720,
            fx=912.0,
            fy=911.3,
            cx=638.0,
            cy=363.2,
            encoding="bgr8",
            seed=12,
            duration_s=5.0,
            defocus_sigma_px=1.1,
        ),
        ForeignScene(
            "d435_640_jpeg",
            width=640,
            height=480,
            fx=615.2,
            fy=615.4,
            cx=318.6,
            cy=243.9,
            encoding="jpeg",
            jpeg_quality=80,
            seed=13,
            duration_s=6.0,
            room_light=1.3,
        ),
        ForeignScene(
            "d435_424_sqlite",
            width=424,
            height=240,
            fx=304.0,
            fy=303.8,
            cx=212.7,
            cy=121.0,
            fmt="rosbag2-sqlite3",
            seed=14,
            duration_s=6.0,
            tf_static=False,
            defocus_sigma_px=0.5,
        ),
        ForeignScene(
            "d435_424_led_off",
            width=424,
            height=240,
            fx=304.0,
            fy=303.8,
            cx=212.7,
            cy=121.0,
            seed=16,
            duration_s=5.0,
            defocus_sigma_px=0.5,
            led_lit=False,
        ),
        ForeignScene(
            "d435_640_white_arm_bag",
            width=640,
            height=480,
            fx=615.2,
            fy=615.4,
            cx=318.6,
            cy=243.9,
            fmt="ros1-bag",
            seed=15,
            duration_s=5.0,
            arm_albedo=0.45,
            room_light=1.2,
        ),
    )
}


# -- the camera ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Camera:
    scene: ForeignScene
    optical2world: np.ndarray = field(repr=False)

    @property
    def K(self) -> np.ndarray:
        s = self.scene
        return np.array([[s.fx, 0.0, s.cx], [0.0, s.fy, s.cy], [0.0, 0.0, 1.0]])

    def to_optical(self, points_world: np.ndarray) -> np.ndarray:
        w2o = invert_transform(self.optical2world)
        return np.asarray(points_world) @ w2o[:3, :3].T + w2o[:3, 3]

    def pixels(self, points_optical: np.ndarray) -> np.ndarray:
        """(u, v) [N, 2] of optical-frame points [N, 3], plumb_bob distortion, pixel centres at integers."""
        p = np.atleast_2d(points_optical)
        z = np.where(p[:, 2] > 1e-6, p[:, 2], np.nan)
        x, y = p[:, 0] / z, p[:, 1] / z
        k1, k2, p1, p2, k3 = self.scene.distortion
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([self.scene.fx * xd + self.scene.cx, self.scene.fy * yd + self.scene.cy], axis=1)

    def rays_optical(self) -> np.ndarray:
        """Undistorted ray directions (z = 1) of every pixel [H, W, 3]."""
        s = self.scene
        grid = np.stack(np.meshgrid(np.arange(s.width), np.arange(s.height)), axis=-1).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(grid.astype(np.float64), self.K, np.array(s.distortion)).reshape(-1, 2)
        return np.concatenate([norm, np.ones((len(norm), 1))], axis=1).reshape(s.height, s.width, 3)


def make_camera(scene: ForeignScene) -> Camera:
    link2world = transform_from_xyz_rpy(scene.camera_xyz, scene.camera_rpy)
    return Camera(scene, link2world @ optical2link_transform())


# -- the arm ---------------------------------------------------------------------------------------------
def arm_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """World points [N, 8, 3]: base, the six link origins, the LED (TCP)."""
    q = np.atleast_2d(q)
    links = link_transforms(robot.dh_table(), q)
    t = np.broadcast_to(robot.base2world, (len(q), 4, 4)).copy()
    pts = [t[:, :3, 3].copy()]
    for i in range(6):
        t = t @ links[:, i]
        pts.append(t[:, :3, 3].copy())
    pts.append((t @ robot.tool2flange)[:, :3, 3])
    return np.stack(pts, axis=1)


# capsule radii (m) of the segments base->1, 1->2, ... 6->LED; the last stops short of the LED
LINK_RADII_M = (0.035, 0.03, 0.026, 0.024, 0.022, 0.02, 0.014)
TOOL_STOP_M = 0.016  # the tool capsule ends this far before the LED centre
HOUSING_RADIUS_M = 0.008  # the black LED housing (depth at the LED)
LED_CORE_GAIN = 40.0  # the core's peak radiance at 0.5 m, against 1.0 = clipping at unit gain


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return s**3 * (10 - 15 * s + 6 * s * s)


@dataclass(frozen=True)
class Plan:
    """Joint waypoints with times: move from knot i to i + 1 over [t_i, t_i + move_i], then dwell."""

    starts: np.ndarray  # [S] segment start times (s)
    moves: np.ndarray  # [S] move durations
    q0: np.ndarray  # [S, 6]
    q1: np.ndarray  # [S, 6]

    def joints(self, t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        i = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.starts) - 1)
        s = np.clip((t - self.starts[i]) / self.moves[i], 0.0, 1.0)
        return self.q0[i] + (self.q1[i] - self.q0[i]) * _min_jerk(s)[:, None]


def plan_motion(robot: Robot, camera: Camera, scene: ForeignScene, rng: np.random.Generator) -> Plan:
    """Waypoints with the LED in view (margin 15 % of the frame), depth 0.3-0.85 m, a few out of view."""
    s = scene
    mid, half = (robot.lower + robot.upper) / 2, (robot.upper - robot.lower) / 2
    pool = rng.uniform(mid - 0.6 * half, mid + 0.6 * half, size=(4000, 6))
    led = camera.to_optical(arm_points(robot, pool)[:, -1])
    uv = camera.pixels(led)
    mu, mv = 0.15 * s.width, 0.15 * s.height
    inside = (uv[:, 0] > mu) & (uv[:, 0] < s.width - mu) & (uv[:, 1] > mv) & (uv[:, 1] < s.height - mv)
    good = pool[inside & (led[:, 2] > 0.3) & (led[:, 2] < 0.85)]
    outside = pool[((uv[:, 0] < -0.1 * s.width) | (uv[:, 0] > 1.1 * s.width)) & (led[:, 2] > 0.3)]
    if len(good) < 20:
        raise RuntimeError(f"{s.name}: the LED is rarely in view from this camera pose")
    ok = inside & (led[:, 2] > 0.3) & (led[:, 2] < 0.85)
    hidden = pool[ok & _behind_links(robot, camera, pool, scene)]
    knots = [good[rng.integers(len(good))]]
    starts, moves, q0, q1 = [], [], [], []
    t = 0.3
    # the first move goes behind a link, the second out of view (then every fourth), so short sessions hold both
    hidden_at = {1} if s.hidden_waypoint else set()
    out_at = set([2, 6, 10, 14][: s.out_of_view_waypoints])
    while t < s.duration_s + 1.0:
        pick = good
        if len(knots) in out_at and len(outside):
            pick = outside
        elif len(knots) in hidden_at and len(hidden):
            pick = hidden
        # the nearest few of a random sample: moves of 0.3-1 rad, as jogging a desktop arm
        cand = pick[rng.integers(len(pick), size=12)]
        step = np.abs(cand - knots[-1]).max(axis=1)
        q_next = cand[np.argmin(np.abs(step - rng.uniform(0.3, 0.9)))]
        move = max(float(np.abs(q_next - knots[-1]).max()) / rng.uniform(0.5, 1.0), 0.6)
        starts.append(t)
        moves.append(move)
        q0.append(knots[-1])
        q1.append(q_next)
        knots.append(q_next)
        brief = pick is not good  # through a hidden or out-of-view waypoint without dwelling there
        t += move + (0.05 if brief else rng.uniform(0.25, 0.9))
    return Plan(np.array(starts), np.array(moves), np.array(q0), np.array(q1))


def _behind_links(robot: Robot, camera: Camera, q: np.ndarray, scene: ForeignScene) -> np.ndarray:
    """[N] whether a link (base to wrist) covers the LED's centre in the image, nearer the camera than it."""
    pts = camera.to_optical(arm_points(robot, q).reshape(-1, 3)).reshape(len(q), -1, 3)
    uv = camera.pixels(pts.reshape(-1, 3)).reshape(len(q), -1, 2)
    led_uv, led_z = uv[:, -1], pts[:, -1, 2]
    covered = np.zeros(len(q), dtype=bool)
    for i in range(6):
        a, b = uv[:, i], uv[:, i + 1]
        ab = b - a
        f = np.clip(((led_uv - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-9), 0.0, 1.0)
        gap = np.linalg.norm(a + ab * f[:, None] - led_uv, axis=1)
        z = pts[:, i, 2] + (pts[:, i + 1, 2] - pts[:, i, 2]) * f
        radius_px = LINK_RADII_M[i] * scene.fx / np.maximum(z, 1e-3)
        covered |= (gap < 0.7 * radius_px) & (z < led_z - 0.02)
    return covered


# -- the room --------------------------------------------------------------------------------------------
def _noise_field(rng: np.random.Generator, h: int, w: int, scales: tuple[int, ...]) -> np.ndarray:
    out = np.zeros((h, w), np.float32)
    for k, cell in enumerate(scales):
        small = rng.standard_normal((max(h // cell, 2), max(w // cell, 2))).astype(np.float32)
        out += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) / (k + 1)
    return out / max(float(np.abs(out).max()), 1e-6)


@dataclass
class Room:
    radiance: np.ndarray  # [H, W, 3] float32 linear (1.0 clips at unit gain)
    depth: np.ndarray  # [H, W] float32 m along the optical axis (0: nothing)
    distractors: list[tuple[str, float, float]]  # (kind, u, v) of the static false-LED candidates


def build_room(camera: Camera, scene: ForeignScene, rng: np.random.Generator) -> Room:
    s = scene
    h, w = s.height, s.width
    rays_o = camera.rays_optical()
    o2w = camera.optical2world
    origin = o2w[:3, 3]
    rays_w = rays_o @ o2w[:3, :3].T  # direction per unit optical z
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = -origin[2] / rays_w[..., 2]
        t_wall = (-0.40 - origin[0]) / rays_w[..., 0]
    t_table = np.where(t_table > 0, t_table, np.inf)
    t_wall = np.where(t_wall > 0, t_wall, np.inf)
    on_table = t_table < t_wall
    z = np.minimum(t_table, t_wall).astype(np.float32)  # optical z (rays have z = 1)
    z = np.where(np.isfinite(z), z, 0).astype(np.float32)
    hit = origin + rays_w * z[..., None]
    light = s.room_light
    rad = np.zeros((h, w, 3), np.float32)
    # wood: stripes along world y, grain noise; wall: off-white, gently shaded, with a lamp's patch
    grain = _noise_field(rng, h, w, (3, 17, 61))
    stripes = 0.5 + 0.5 * np.sin(hit[..., 1] * 90.0 + 3.0 * grain)
    wood = np.array([0.23, 0.13, 0.065], np.float32) * (0.75 + 0.3 * stripes[..., None] + 0.1 * grain[..., None])
    wall_shade = 0.85 + 0.15 * _noise_field(rng, h, w, (40, 120))[..., None]
    wall = np.array([0.30, 0.29, 0.26], np.float32) * wall_shade
    lamp = np.exp(-((hit[..., 1] - 0.45) ** 2 + (hit[..., 2] - 0.75) ** 2) / (2 * 0.08**2)).astype(np.float32)
    wall = wall + 1.6 * lamp[..., None] * np.array([1.0, 0.98, 0.9], np.float32)
    rad[:] = np.where(on_table[..., None], wood, wall) * light
    # a poster on the wall: an orange-red block and a blue one
    poster = (~on_table) & (np.abs(hit[..., 1] + 0.05) < 0.12) & (np.abs(hit[..., 2] - 0.42) < 0.09)
    rad[poster] = np.array([0.42, 0.09, 0.03], np.float32) * light
    poster2 = (~on_table) & (np.abs(hit[..., 1] - 0.18) < 0.06) & (np.abs(hit[..., 2] - 0.40) < 0.06)
    rad[poster2] = np.array([0.05, 0.10, 0.28], np.float32) * light
    depth = z.copy()
    distractors: list[tuple[str, float, float]] = []

    def table_point(fu: float, fv: float) -> np.ndarray | None:
        uu, vv = int(fu * (w - 1)), int(fv * (h - 1))
        return hit[vv, uu] if on_table[vv, uu] else None

    # the red cup: a cylinder standing on the table
    cup = table_point(0.14, 0.78)
    if cup is not None:
        ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        ring = np.stack([np.cos(ang) * 0.04, np.sin(ang) * 0.04, np.zeros_like(ang)], axis=1)
        pts = np.concatenate([cup + ring, cup + ring + [0, 0, 0.095]])
        po = camera.to_optical(pts)
        uv = camera.pixels(po)
        hull = cv2.convexHull(np.rint(uv * 4).astype(np.int32))
        mask = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_AA, shift=2)
        m = mask.astype(bool)
        cu = float(uv[:, 0].mean())
        span = max(float(np.ptp(uv[:, 0])), 2.0)
        cols = np.arange(w, dtype=np.float32)
        shade = np.clip(1.0 - 0.8 * ((cols - cu) / span) ** 2, 0.2, 1.0)[None, :].repeat(h, 0)
        rad[m] = np.array([0.50, 0.035, 0.03], np.float32) * light * shade[m][:, None]
        depth[m] = float(po[:, 2].min())
        # the specular streak: a short vertical highlight left of centre, saturating white
        top, bottom = np.nonzero(m.any(axis=1))[0][[0, -1]]
        gu = cu - 0.22 * span
        gv0, gv1 = top + 0.25 * (bottom - top), top + 0.45 * (bottom - top)
        _add_glint(rad, gu, 0.5 * (gv0 + gv1), sigma=(0.9, 0.25 * (gv1 - gv0) + 0.8), peak=3.5)
        distractors.append(("cup_glint", gu, 0.5 * (gv0 + gv1)))
    # the cable: an orange-red curve across the table
    cable = [table_point(0.55 + 0.4 * f, 0.93 - 0.12 * math.sin(3 * f)) for f in np.linspace(0, 1, 30)]
    pts = np.array([p for p in cable if p is not None])
    if len(pts) > 2:
        po = camera.to_optical(pts + np.array([0.0, 0.0, 0.004]))
        uv = camera.pixels(po)
        thick = max(round(0.006 * s.fx / float(po[:, 2].mean())), 2)
        overlay = np.zeros((h, w), np.uint8)
        cv2.polylines(overlay, [np.rint(uv).astype(np.int32)], False, 1, thick, cv2.LINE_AA)
        rad[overlay > 0] = np.array([0.55, 0.14, 0.03], np.float32) * light
    # a small metal part with a white glint (no red around it)
    metal = table_point(0.80, 0.70)
    if metal is not None:
        uv = camera.pixels(camera.to_optical(metal[None]))[0]
        size = max(int(0.012 * s.fx / 0.6), 2)
        cv2.rectangle(
            rad,
            (int(uv[0]) - size, int(uv[1]) - size // 2),
            (int(uv[0]) + size, int(uv[1]) + size // 2),
            (0.35 * light, 0.36 * light, 0.38 * light),
            -1,
        )
        _add_glint(rad, uv[0] + 0.3 * size, uv[1], sigma=(1.0, 1.0), peak=4.0)
        distractors.append(("metal_glint", float(uv[0] + 0.3 * size), float(uv[1])))
    return Room(rad, depth, distractors)


def _add_glint(rad: np.ndarray, u: float, v: float, sigma: tuple[float, float], peak: float) -> None:
    h, w = rad.shape[:2]
    r = int(4 * max(sigma)) + 2
    u0, u1, v0, v1 = max(int(u) - r, 0), min(int(u) + r + 1, w), max(int(v) - r, 0), min(int(v) + r + 1, h)
    if u0 >= u1 or v0 >= v1:
        return
    cols, rows = np.arange(u0, u1, dtype=np.float32), np.arange(v0, v1, dtype=np.float32)[:, None]
    g = np.exp(-0.5 * (((cols - u) / sigma[0]) ** 2 + ((rows - v) / sigma[1]) ** 2)) * peak
    rad[v0:v1, u0:u1] += g[..., None] * np.array([1.0, 0.97, 0.92], np.float32)


# -- one frame -------------------------------------------------------------------------------------------
@dataclass
class FrameArt:
    color: np.ndarray  # uint8 RGB
    depth_mm: np.ndarray  # uint16
    led_u: float
    led_v: float
    led_optical: np.ndarray
    in_view: bool
    occluded_fraction: float
    depth_valid_fraction: float
    arm_glint: tuple[float, float] | None


class Renderer:
    """Frames of one scene: the room once, then arm, LED and camera per frame."""

    def __init__(self, scene: ForeignScene, robot: Robot, rng: np.random.Generator) -> None:
        self.scene, self.robot, self.rng = scene, robot, rng
        self.camera = make_camera(scene)
        self.room = build_room(self.camera, scene, rng)
        h, w = scene.height, scene.width
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - scene.cx) / (0.5 * w)) ** 2 + ((yy - scene.cy) / (0.5 * w)) ** 2
        self.vignette = (1.0 - 0.28 * r2)[..., None].astype(np.float32)
        self.gamma = (np.power(np.arange(4096) / 4095.0, 1 / 2.2) * 255.0 + 0.5).astype(np.uint8)
        self.corr_noise_cell = max(w // 40, 2)

    def frame(self, t_s: float, q_at, gain: float, exposure_s: float) -> FrameArt:
        s, cam, rng = self.scene, self.camera, self.rng
        h, w = s.height, s.width
        rad = self.room.radiance.copy()
        depth = self.room.depth.copy()
        q = q_at(np.array([t_s]))[0]
        pts_o = cam.to_optical(arm_points(self.robot, q)[0])
        led_o = pts_o[-1]
        led_uv = cam.pixels(led_o[None])[0]
        # arm pieces, far to near; those nearer than the LED make its cover
        pieces = []
        for i in range(7):
            a, b = pts_o[i], pts_o[i + 1]
            if i == 6:
                length = np.linalg.norm(b - a)
                b = a + (b - a) * max(length - TOOL_STOP_M, 0.0) / max(length, 1e-9)
            for k in range(6):
                p0, p1 = a + (b - a) * (k / 6), a + (b - a) * ((k + 1) / 6)
                pieces.append((0.5 * (p0[2] + p1[2]), p0, p1, LINK_RADII_M[i]))
        pieces.append((led_o[2] + 0.002, led_o, led_o, HOUSING_RADIUS_M))
        pieces.sort(key=lambda p: -p[0])
        cover = np.zeros((h, w), np.uint8)
        light = np.array([-0.3, -0.5, -0.8])
        light /= np.linalg.norm(light)
        for zc, p0, p1, radius in pieces:
            if zc <= 0.05:
                continue
            uv = cam.pixels(np.array([p0, p1]))
            if not np.isfinite(uv).all() or np.abs(uv).max() > 4 * (w + h):
                continue
            thick = max(round(2 * radius * s.fx / zc), 1)
            seg = np.rint(uv * 4).astype(np.int32)
            is_housing = radius == HOUSING_RADIUS_M
            axis = p1 - p0
            shade = 0.6 + 0.4 * abs(float(np.dot(axis / (np.linalg.norm(axis) + 1e-9), light)))
            albedo = 0.03 if is_housing else s.arm_albedo * shade
            value = (albedo * s.room_light, albedo * s.room_light, 1.05 * albedo * s.room_light)
            pt0, pt1 = tuple(int(x) for x in seg[0]), tuple(int(x) for x in seg[1])
            cv2.line(rad, pt0, pt1, value, thick, cv2.LINE_AA, shift=2)
            # the housing is drawn behind the LED's light but its depth is the LED's (the TCP)
            cv2.line(depth, pt0, pt1, float(led_o[2] if is_housing else zc), thick, cv2.LINE_8, shift=2)
            if not is_housing and zc < led_o[2] - 0.005:
                cv2.line(cover, pt0, pt1, 1, thick, cv2.LINE_AA, shift=2)
        # a moving specular glint on a link, in some frames
        arm_glint = None
        if rng.random() < 0.25:
            i = int(rng.integers(1, 5))
            p = pts_o[i] + (pts_o[i + 1] - pts_o[i]) * rng.uniform(0.2, 0.8)
            guv = cam.pixels(p[None])[0]
            if np.isfinite(guv).all() and np.hypot(*(guv - led_uv)) > 12:
                _add_glint(rad, guv[0], guv[1], sigma=(0.8, 1.6), peak=2.5)
                arm_glint = (float(guv[0]), float(guv[1]))
        # the LED, integrated over the exposure along its path
        occluded = 0.0
        in_view = bool(np.isfinite(led_uv).all() and -3 <= led_uv[0] <= w + 2 and -3 <= led_uv[1] <= h + 2)
        in_view &= bool(led_o[2] > 0.05)
        if in_view and s.led_lit:
            n_sub = 9
            sub_t = t_s + exposure_s * (np.arange(n_sub) + 0.5 - n_sub / 2) / n_sub
            sub_uv = cam.pixels(cam.to_optical(arm_points(self.robot, q_at(sub_t))[:, -1]))
            sigma = max(s.led_core_sigma_m * s.fx / led_o[2], 0.5)
            halo = 3.0 * sigma + 1.5
            reach = int(6 * halo + 2)
            u0 = max(int(np.floor(sub_uv[:, 0].min())) - reach, 0)
            u1 = min(int(np.ceil(sub_uv[:, 0].max())) + reach + 1, w)
            v0 = max(int(np.floor(sub_uv[:, 1].min())) - reach, 0)
            v1 = min(int(np.ceil(sub_uv[:, 1].max())) + reach + 1, h)
            if u0 < u1 and v0 < v1:
                cols = np.arange(u0, u1, dtype=np.float32)[None, :, None]
                rows = np.arange(v0, v1, dtype=np.float32)[:, None, None]
                d2 = (cols - sub_uv[None, None, :, 0]) ** 2 + (rows - sub_uv[None, None, :, 1]) ** 2
                core = np.exp(-0.5 * d2 / sigma**2).mean(axis=2)
                glow = np.exp(-0.5 * d2 / halo**2).mean(axis=2)
                # an LED is hundreds of times brighter than the lit wall: the core clips over a few
                # sigma (white, pink at its rim where green and blue stop clipping), the halo clips red
                amp = LED_CORE_GAIN * (0.5 / led_o[2])
                patch = np.stack(
                    [amp * core + 1.6 * glow, 0.5 * amp * core + 0.06 * glow, 0.55 * amp * core + 0.08 * glow], axis=-1
                ).astype(np.float32)
                shown = 1.0 - cv2.GaussianBlur(cover.astype(np.float32), (0, 0), 0.7)[v0:v1, u0:u1]
                # the share of the white core hidden (where green clips too, so the core shows white): a
                # cover over the halo alone is not occlusion of the LED
                white = (0.5 * amp * gain * core >= 1.0).astype(np.float32)
                total = float(white.sum())
                occluded = 1.0 - float((white * shown).sum()) / total if total > 0 else 1.0
                rad[v0:v1, u0:u1] += patch * shown[..., None]
        # the camera: exposure, defocus, vignetting, Bayer + noise, 12 bits, demosaic, gamma
        rad *= gain
        rad = cv2.GaussianBlur(rad, (0, 0), s.defocus_sigma_px)
        rad *= self.vignette
        mosaic = np.empty((h, w), np.float32)
        mosaic[0::2, 0::2] = rad[0::2, 0::2, 0]
        mosaic[0::2, 1::2] = rad[0::2, 1::2, 1]
        mosaic[1::2, 0::2] = rad[1::2, 0::2, 1]
        mosaic[1::2, 1::2] = rad[1::2, 1::2, 2]
        np.clip(mosaic, 0.0, 1.0, out=mosaic)
        mosaic += rng.standard_normal((h, w), dtype=np.float32) * np.sqrt(0.0015 * mosaic + 0.00002)
        raw = np.clip(mosaic * 4095.0 + 0.5, 0, 4095).astype(np.uint16)
        rgb16 = cv2.cvtColor(raw, cv2.COLOR_BayerBG2RGB)  # OpenCV's BG names this RGGB layout
        color = self.gamma[np.minimum(rgb16, 4095)]
        depth_mm, valid_fraction = self._depth(depth, led_uv, led_o[2] if in_view else np.nan)
        return FrameArt(
            color, depth_mm, float(led_uv[0]), float(led_uv[1]), led_o, in_view, occluded, valid_fraction, arm_glint
        )

    def _depth(self, depth: np.ndarray, led_uv: np.ndarray, led_z: float) -> tuple[np.ndarray, float]:
        rng = self.rng
        h, w = depth.shape
        z = depth
        scale = (z / 0.5) ** 2
        cell = self.corr_noise_cell
        corr = cv2.resize(rng.standard_normal((h // cell + 1, w // cell + 1)).astype(np.float32), (w, h))
        noisy = z + scale * (0.0011 * rng.standard_normal((h, w), dtype=np.float32) + 0.0008 * corr)
        # holes: a band at depth edges (the IR shadow and flying pixels), and speckle
        edges = (cv2.dilate(z, np.ones((3, 3))) - cv2.erode(z, np.ones((3, 3)))) > 0.03
        k = max(1, round(1.5 * w / 848))  # the band's half-width, ~2 px at 848x480
        band = cv2.dilate(edges.astype(np.uint8), np.ones((2 * k - 1, 2 * k + 1), np.uint8)).astype(bool)
        holes = (band & (rng.random((h, w)) < 0.75)) | (rng.random((h, w)) < 0.01) | (z <= 0) | (z > 4.0)
        mm = np.where(holes, 0, np.rint(noisy * 1000.0)).astype(np.uint16)
        valid = math.nan
        if np.isfinite(led_z) and np.isfinite(led_uv).all():
            ru, rv = round(led_uv[0]), round(led_uv[1])
            half = DEPTH_HALF_PX
            win = mm[max(rv - half, 0) : rv + half + 1, max(ru - half, 0) : ru + half + 1].astype(np.float64) / 1000
            on = (win > 0) & (np.abs(win - led_z) < 0.02)
            valid = float(on.sum()) / (2 * half + 1) ** 2
        return mm, valid


# -- a session -------------------------------------------------------------------------------------------
def _gain(t: np.ndarray, scene: ForeignScene, rng: np.random.Generator) -> np.ndarray:
    phase = rng.uniform(0, 2 * np.pi)
    step = np.where(t >= scene.exposure_step_at_s, rng.choice([-0.35, 0.3]), 0.0)
    return np.exp(0.2 * np.sin(2 * np.pi * t / 5.0 + phase) + step)


def _quaternion(rpy: tuple[float, float, float]) -> list[float]:
    return Rotation.from_euler("xyz", rpy).as_quat().tolist()  # extrinsic x-y-z = Rz Ry Rx, (x, y, z, w)


def write_scene(scene: ForeignScene, folder: Path, robot: Robot | None = None) -> tuple[Path, pd.DataFrame]:
    """Write one scene's recording into ``folder`` and return its path and truth (one row per colour frame)."""
    robot = robot or load_robot(ROBOT_FILE)
    rng = np.random.default_rng(scene.seed)
    renderer = Renderer(scene, robot, rng)
    plan = plan_motion(robot, renderer.camera, scene, rng)
    n = int(scene.duration_s * 30)
    stamps = START_NS + 200_000_000 + np.arange(n) * 33_333_333 + rng.integers(-800_000, 800_000, n)
    t_frames = (stamps - START_NS) * 1e-9
    gains = _gain(t_frames, scene, rng)
    exposures = np.clip(0.012 / gains, 0.004, 0.025)
    # joint states at 125 Hz, encoder noise, optional gap
    n_j = int((scene.duration_s + 0.5) * 125)
    jt = START_NS + np.arange(n_j) * 8_000_000 + rng.integers(-300_000, 300_000, n_j)
    if scene.joint_gap_at_s is not None:
        t_j = (jt - START_NS) * 1e-9
        jt = jt[(t_j < scene.joint_gap_at_s) | (t_j > scene.joint_gap_at_s + JOINT_GAP_S)]
    q_j = plan.joints((jt - START_NS) * 1e-9) + rng.normal(0, 1e-4, (len(jt), 6))
    order = [int(name[-1]) - 1 if name != "gripper" else -1 for name in MESSAGE_JOINTS]
    joint_events = [
        Event(
            TOPICS["joint_states"],
            "sensor_msgs/msg/JointState",
            int(stamp + rng.integers(500_000, 3_000_000)),
            {
                "stamp": int(stamp),
                "frame": "",
                "names": list(MESSAGE_JOINTS),
                "position": [0.012 if k < 0 else float(q[k]) for k in order],
            },
        )
        for stamp, q in zip(jt, q_j, strict=True)
    ]
    drop_depth = rng.random(n) < scene.depth_drop_fraction
    truth_rows: list[dict[str, Any]] = []
    k = [scene.fx, 0.0, scene.cx, 0.0, scene.fy, scene.cy, 0.0, 0.0, 1.0]

    def frames() -> Iterator[Event]:
        for i in range(n):
            stamp = int(stamps[i])
            art = renderer.frame(float(t_frames[i]), plan.joints, float(gains[i]), float(exposures[i]))
            arrival = stamp + int(rng.integers(28_000_000, 40_000_000))
            events = [_color_event(scene, art.color, stamp, arrival)]
            events.append(
                Event(
                    TOPICS["camera_info"],
                    "sensor_msgs/msg/CameraInfo",
                    arrival - 1_000_000,
                    {
                        "stamp": stamp,
                        "frame": OPTICAL_FRAME,
                        "width": scene.width,
                        "height": scene.height,
                        "k": k,
                        "d": list(scene.distortion),
                    },
                )
            )
            if not drop_depth[i]:
                events.append(
                    Event(
                        TOPICS["depth"],
                        "sensor_msgs/msg/Image",
                        arrival + 2_500_000,
                        {"stamp": stamp, "frame": OPTICAL_FRAME, "encoding": "16UC1", "pixels": art.depth_mm},
                    )
                )
            truth_rows.append(_truth_row(scene, i, stamp, art, plan, jt, drop_depth[i]))
            yield from sorted(events, key=lambda e: e.log_time_ns)

    head: list[Event] = []
    if scene.tf_static:
        head.append(
            Event(
                TOPICS["tf_static"],
                "tf2_msgs/msg/TFMessage",
                START_NS,
                {
                    "transforms": [
                        (START_NS, "world", "camera_link", list(scene.camera_xyz), _quaternion(scene.camera_rpy)),
                        (START_NS, "camera_link", OPTICAL_FRAME, [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5]),
                    ]
                },
            )
        )
    stream = heapq.merge(head, joint_events, frames(), key=lambda e: e.log_time_ns)
    path = folder / recording_name(scene)
    _write(stream, path, scene.fmt)
    truth = pd.DataFrame(truth_rows)
    truth.attrs["distractors"] = renderer.room.distractors
    return path, truth


def recording_name(scene: ForeignScene) -> str:
    """The scene's recording file (or rosbag2 folder) name."""
    return scene.name + {"mcap-ros2": ".mcap", "ros1-bag": ".bag"}.get(scene.fmt, "")


def _color_event(scene: ForeignScene, rgb: np.ndarray, stamp: int, arrival: int) -> Event:
    if scene.encoding == "jpeg":
        ok, data = cv2.imencode(
            ".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality]
        )
        if not ok:
            raise RuntimeError("cv2.imencode failed")
        return Event(
            TOPICS["compressed"],
            "sensor_msgs/msg/CompressedImage",
            arrival,
            {"stamp": stamp, "frame": OPTICAL_FRAME, "format": "rgb8; jpeg compressed bgr8", "data": data.reshape(-1)},
        )
    pixels = rgb[..., ::-1] if scene.encoding == "bgr8" else rgb
    return Event(
        TOPICS["color"],
        "sensor_msgs/msg/Image",
        arrival,
        {"stamp": stamp, "frame": OPTICAL_FRAME, "encoding": scene.encoding, "pixels": np.ascontiguousarray(pixels)},
    )


def _truth_row(
    scene: ForeignScene, i: int, stamp: int, art: FrameArt, plan: Plan, joint_stamps: np.ndarray, no_depth: bool
) -> dict[str, Any]:
    q = plan.joints(np.array([(stamp - START_NS) * 1e-9]))[0]
    j = np.searchsorted(joint_stamps, stamp)
    gap = max(stamp - joint_stamps[j - 1], joint_stamps[j] - stamp) * 1e-9 if 0 < j < len(joint_stamps) else math.inf
    inside = art.in_view and 0 <= art.led_u <= scene.width - 1 and 0 <= art.led_v <= scene.height - 1
    visible = inside and scene.led_lit and art.occluded_fraction < HIDDEN_OCCLUSION
    clear = visible and art.occluded_fraction <= CLEAR_OCCLUSION
    depth_ok = (not no_depth) and bool(art.depth_valid_fraction >= DEPTH_MIN_VALID)
    joints_ok = gap <= 0.1
    expected = clear and depth_ok and joints_ok
    near_edge = art.in_view and min(art.led_u, art.led_v, scene.width - 1 - art.led_u, scene.height - 1 - art.led_v) < 6
    ambiguous = (
        (visible and CLEAR_OCCLUSION < art.occluded_fraction <= HALF_OCCLUSION)
        or (visible and not no_depth and abs(art.depth_valid_fraction - DEPTH_MIN_VALID) < 0.12)
        or abs(gap - 0.1) < 0.01
        or near_edge
    )
    return {
        "frame_index": i,
        "stamp_ns": stamp,
        "led_u_true": art.led_u,
        "led_v_true": art.led_v,
        "led_x_opt": float(art.led_optical[0]),
        "led_y_opt": float(art.led_optical[1]),
        "led_z_opt": float(art.led_optical[2]),
        "in_view": inside,
        "visible": visible,
        "occluded_fraction": art.occluded_fraction,
        "depth_frame": not no_depth,
        "depth_valid_true": art.depth_valid_fraction,
        "joint_gap_true_s": gap,
        "arm_glint": art.arm_glint is not None,
        "expected_accepted": expected,
        "ambiguous": bool(ambiguous),
        **{f"joint_{k + 1}_true": float(q[k]) for k in range(6)},
    }


def _write(stream: Iterator[Event], path: Path, fmt: str) -> None:
    if fmt == "mcap-ros2":
        builder = Builder(ros1=False)
        with path.open("wb") as f:
            writer = McapWriter(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="foreign-scenes")
            schemas: dict[str, int] = {}
            channels: dict[str, int] = {}
            for event in stream:
                if event.msgtype not in schemas:
                    text = builder.store.generate_msgdef(event.msgtype, ros_version=2)[0]
                    schemas[event.msgtype] = writer.register_schema(event.msgtype, "ros2msg", text.encode())
                if event.topic not in channels:
                    channels[event.topic] = writer.register_channel(event.topic, "cdr", schemas[event.msgtype])
                writer.add_message(
                    channels[event.topic], event.log_time_ns, builder.serialize(event), event.log_time_ns
                )
            writer.finish()
    elif fmt == "ros1-bag":
        builder = Builder(ros1=True)
        writer1 = Bag1Writer(path)
        writer1.set_compression(Bag1Writer.CompressionFormat.LZ4)
        with writer1:
            conns: dict[str, Any] = {}
            for event in stream:
                if event.topic not in conns:
                    conns[event.topic] = writer1.add_connection(event.topic, event.msgtype, typestore=builder.store)
                writer1.write(conns[event.topic], event.log_time_ns, builder.serialize(event))
    elif fmt == "rosbag2-sqlite3":
        builder = Builder(ros1=False)
        with Bag2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer2:
            conns2: dict[str, Any] = {}
            for event in stream:
                if event.topic not in conns2:
                    conns2[event.topic] = writer2.add_connection(event.topic, event.msgtype, typestore=builder.store)
                writer2.write(conns2[event.topic], event.log_time_ns, builder.serialize(event))
    else:
        raise ValueError(f"unknown format {fmt!r}")


def contract_params(scene: ForeignScene, folder: Path, allow_rmse: float = 0.025) -> Path:
    """A params file holding only CONTRACT keys, for this scene's topics and camera pose."""
    color = TOPICS["compressed"] if scene.encoding == "jpeg" else TOPICS["color"]
    text = f"""robot: {ROBOT_FILE}
topics:
  joint_states: {TOPICS["joint_states"]}
  color: {color}
  depth: {TOPICS["depth"]}
  camera_info: {TOPICS["camera_info"]}
  deprojected: /camera/deprojection_position
camera:
  world_to_camera_link: {{xyz: {list(scene.camera_xyz)}, rpy: {list(scene.camera_rpy)}}}
sync:
  max_joint_gap_s: 0.1
gate:
  allow_rmse: {allow_rmse}
  x_range: 1.0
split:
  fractions: {{train: 0.8, val: 0.1, test: 0.1}}
  seed: 42
"""
    path = folder / f"{scene.name}.params.yaml"
    path.write_text(text)
    return path


def small(scene: ForeignScene, **changes: Any) -> ForeignScene:
    """The scene at a test's size: 424x240 (intrinsics and defocus scaled, a 4:3 frame cropped to 16:9)."""
    f = 424 / scene.width
    base = dict(
        width=424,
        height=240,
        fx=scene.fx * f,
        fy=scene.fy * f,
        cx=(scene.cx + 0.5) * f - 0.5,
        cy=(scene.cy + 0.5) * f - 0.5 - (scene.height * f - 240) / 2,
        defocus_sigma_px=max(scene.defocus_sigma_px * f, 0.5),
    )
    return replace(scene, **{**base, **changes})


TEST_DURATION_S = 4.0


def at_test_size(name: str) -> ForeignScene:
    """A scene as tests/test_foreign_scenes.py draws it (bench --small too): 424x240, TEST_DURATION_S, the
    joint gap (if any) moved inside that, one effect of each kind per batch (a short session spent behind a
    link or out of view has little left). The LED-off session runs 6 s: shorter, its fit was ill-conditioned
    and refused anyway, so it did not show the collapse the calibration check is for."""
    scene = SCENES[name]
    gap = None if scene.joint_gap_at_s is None else 1.2
    duration = TEST_DURATION_S if scene.led_lit else 6.0
    hidden, out = name == "d435_848_rgb8", int(name == "d435_424_sqlite")
    return small(scene, duration_s=duration, joint_gap_at_s=gap, hidden_waypoint=hidden, out_of_view_waypoints=out)


# -- scoring a run against the truth -----------------------------------------------------------------------
def score(scene: ForeignScene, samples: pd.DataFrame, truth: pd.DataFrame) -> dict[str, Any]:
    """One recording's samples against its truth: precision / recall of accepted frames (ambiguous frames
    left out), LED pixel error (px), 3-D error in the world (mm; the product's world is its own calibrated
    camera pose) and in the optical frame (its pixel and depth), accepted frames off the LED, and why the
    frames that should have been accepted were not."""
    m = samples.merge(truth, on="stamp_ns", how="inner", validate="one_to_one", suffixes=("", "_t"))
    accepted = (m["status"] == "accepted").to_numpy()
    expected = m["expected_accepted"].to_numpy(bool)
    scored = ~m["ambiguous"].to_numpy(bool)
    tp = int((accepted & expected & scored).sum())
    fp = int((accepted & ~expected & scored).sum())
    fn = int((~accepted & expected & scored).sum())
    err = np.hypot(m["led_u"] - m["led_u_true"], m["led_v"] - m["led_v_true"]).to_numpy()
    cam = make_camera(scene)
    truth_world = apply_transform(cam.optical2world, m[["led_x_opt", "led_y_opt", "led_z_opt"]].to_numpy())
    measured = m[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy(float)
    err3 = np.linalg.norm(measured - truth_world, axis=1) * 1000.0
    # the product's own measurement in the optical frame (its pixel and depth, undistorted with camera_info)
    uv = m[["led_u", "led_v"]].to_numpy(float).reshape(-1, 1, 2)
    ray = cv2.undistortPoints(np.nan_to_num(uv), cam.K, np.array(scene.distortion)).reshape(-1, 2)
    optical = np.column_stack([ray * m["depth_m"].to_numpy(float)[:, None], m["depth_m"].to_numpy(float)])
    err_cam = np.linalg.norm(optical - m[["led_x_opt", "led_y_opt", "led_z_opt"]].to_numpy(), axis=1) * 1000.0
    acc_cam = err_cam[accepted & m["visible"].to_numpy(bool)]
    acc_cam = acc_cam[np.isfinite(acc_cam)]
    acc_err = err[accepted & m["visible"].to_numpy(bool)]
    acc_err = acc_err[np.isfinite(acc_err)]
    acc_err3 = err3[accepted & m["visible"].to_numpy(bool)]
    acc_err3 = acc_err3[np.isfinite(acc_err3)]
    off = accepted & ~(np.nan_to_num(err, nan=1e9) <= OFF_LED_PX)
    missed = m.loc[expected & scored & ~accepted, "status"].value_counts().to_dict()
    return {
        "frames": len(m),
        "expected": int((expected & scored).sum()),
        "accepted": int(accepted.sum()),
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(tp + fn, 1),
        "px_med": float(np.median(acc_err)) if acc_err.size else np.nan,
        "px_p95": float(np.percentile(acc_err, 95)) if acc_err.size else np.nan,
        "px_max": float(acc_err.max()) if acc_err.size else np.nan,
        "mm_med": float(np.median(acc_err3)) if acc_err3.size else np.nan,
        "mm_p95": float(np.percentile(acc_err3, 95)) if acc_err3.size else np.nan,
        "cam_mm_med": float(np.median(acc_cam)) if acc_cam.size else np.nan,
        "cam_mm_p95": float(np.percentile(acc_cam, 95)) if acc_cam.size else np.nan,
        "off_led": int(off.sum()),
        "acc_occluded": int((accepted & (m["occluded_fraction"] > 0.02)).sum()),
        "missed_by": " ".join(f"{k}:{v}" for k, v in missed.items()),
    }
