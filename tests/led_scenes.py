"""Rendered LED scenes for the detector and depth tests, drawn by the simulator's renderer.

Frames are composed the way a simulated session composes them (``pipeline.simulate.render``: a cached
noise field, then ``draw_scene``), which is ~10x faster than ``render_color`` drawing fresh noise per
frame; a few tests call ``render_color`` itself too.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import cv2
import numpy as np

from pipeline.records import CameraModel
from pipeline.simulate.camera import d435_camera
from pipeline.simulate.render import Distractor, NoiseFields, color_base, draw_scene

SIZES = {"640x480": (640, 480), "424x240": (424, 240)}


def led_radius_px(width: int, depth_m: float) -> float:
    """The LED's apparent radius as a session renders it (1.4 mm bloom, fx = 0.95 * width, >= 1.2 px)."""
    return max(0.0014 * 0.95 * width / depth_m, 1.2)


def jpeg_round_trip(rgb: np.ndarray, quality: int = 90) -> np.ndarray:
    """Encode as JPEG (OpenCV, BGR order as a camera driver would) and decode back to RGB."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


class SceneRenderer:
    """Colour frames of one size: the dark noisy room, distractors, the LED (or none)."""

    def __init__(self, width: int, height: int, seed: int) -> None:
        self.width, self.height = width, height
        self._noise = NoiseFields(color_base(width, height), 3.0, np.random.default_rng(seed), dtype=np.uint8)

    def color(
        self,
        rng: np.random.Generator,
        led_uv: tuple[float, float] | None,
        radius_px: float = 2.5,
        distractors: Sequence[Distractor] = (),
        jpeg: bool = False,
        more_leds: Sequence[tuple[float, float]] = (),
    ) -> np.ndarray:
        """One frame; ``more_leds``: other lights drawn exactly as the LED is (same radius), e.g. a second
        LED-like light that a detector must weigh against the LED."""
        frame = draw_scene(self._noise.next(rng), led_uv, led_radius_px=radius_px, distractors=distractors)
        for uv in more_leds:
            frame = draw_scene(frame, uv, led_radius_px=radius_px)
        return jpeg_round_trip(frame) if jpeg else np.ascontiguousarray(frame)


def spaced_distractors(
    rng: np.random.Generator,
    width: int,
    height: int,
    count: int,
    avoid_uv: tuple[float, float] | None,
    clearance_px: float = 30.0,
) -> tuple[Distractor, ...]:
    """Dull red objects and glints at random, apart from each other and ``clearance_px`` from the LED.

    Sizes span a session's (dull red 5-9 px, glints 1.0-1.6 px at 640 wide) and beyond.
    """
    scale = width / 640.0
    out: list[Distractor] = []
    for i in range(count):
        kind = "dull_red" if i % 2 == 0 else "glint"
        radius = rng.uniform(3.0, 14.0) * scale if kind == "dull_red" else rng.uniform(0.7, 2.5) * scale
        reach = radius if kind == "dull_red" else 3.0 * radius
        for _ in range(200):
            u, v = rng.uniform(0, width), rng.uniform(0, height)
            clear_of_led = avoid_uv is None or np.hypot(u - avoid_uv[0], v - avoid_uv[1]) > clearance_px + reach
            clear_of_others = all(
                np.hypot(u - d.u, v - d.v) > reach + (d.radius_px if d.kind == "dull_red" else 3 * d.radius_px) + 4
                for d in out
            )
            if clear_of_led and clear_of_others:
                out.append(Distractor(kind, float(u), float(v), float(max(radius, 0.6))))
                break
    return tuple(out)


def camera_model(width: int, height: int, distortion: Sequence[float] = (0.0,) * 5) -> CameraModel:
    """A RealSense D435-like colour camera (the simulator's intrinsics) as the pipeline sees it."""
    sim = d435_camera(width, height, (0.0, 0.0, 0.4), (0.0, 0.0, 0.0), np.asarray(distortion, float))
    return CameraModel(
        width=width, height=height, K=sim.K, D=np.asarray(distortion, float), distortion_model="plumb_bob"
    )


# ---------------------------------------------------------------------------------------------- hard scenes

HARD_SIZE = (320, 240)
HARD_JPEG_QUALITY = 75
# A frame is an "edge" frame when the static room's brightness changes by this much (sum of channels,
# per pixel, at gain 1) within EDGE_REACH_PX of the LED: a table edge or a panel's edge beside it.
EDGE_STEP = 30.0
EDGE_REACH_PX = 5


def led_projection(plan):
    """What ingest projects a simulated session's LED with: the nominal arm, the /tf_static camera pose (the
    true pose when the session writes it exactly), the camera_info intrinsics."""
    from pipeline.geometry.transforms import invert_transform, optical2link_transform
    from pipeline.vision.projection import LedProjection

    link2world = plan.camera.camera_link2world if plan.tf_static_link2world is None else plan.tf_static_link2world
    world2optical = invert_transform(link2world @ optical2link_transform())
    return LedProjection(plan.robot, world2optical, plan.camera.K, plan.camera.width, plan.camera.height)


def hard_scene(seed: int, duration_s: float = 6.0, effects=None, detector=None, fk_hints: bool | None = None):
    """One hard scene (every effect of ``SceneEffects.hard()`` unless ``effects`` is given) run through
    detection, cross-frame checks, depth, the local-quadratic sync and the gate, against its truth.

    Returns ``(frames, seconds)``: a DataFrame with one row per colour frame (the truth columns plus
    ``found``, ``u``, ``v``, ``occluded``, ``jump``, ``static_false``, ``px_err``, ``xyz_err_mm``,
    ``status``, ``edge``) and the CPU seconds ``detector`` spent on all frames. The default detector is
    what ingest runs: a :class:`pipeline.vision.detect.LedTracker` over the scene's frames in order, given the FK
    hint of each frame's recorded joints through the nominal arm and the /tf_static camera pose (pass
    ``lambda rgb: detect_led(rgb, DetectParams())`` for the full-frame search of every frame). With
    ``fk_hints`` (the default for the default detector) ``detector`` is called as ``detector(rgb, hint)``.
    """
    import time

    import pandas as pd

    from pipeline.gate.checks import assign_status, rmse_m
    from pipeline.geometry.kinematics import forward_pose
    from pipeline.geometry.transforms import apply_transform
    from pipeline.simulate import SimConfig
    from pipeline.simulate.effects import SceneEffects
    from pipeline.simulate.session import FrameRenderer, plan_session
    from pipeline.sync.stamps import interpolate_joints
    from pipeline.vision.depth import DepthParams, depths_from_windows, optical_from_pixels
    from pipeline.vision.detect import DetectParams, LedTracker, cross_frame_checks

    params = DetectParams()
    fk_hints = detector is None if fk_hints is None else fk_hints
    detector = detector or LedTracker(params).detect
    width, height = HARD_SIZE
    config = SimConfig(
        duration_s=duration_s,
        seed=seed,
        width=width,
        height=height,
        color_encoding="jpeg",
        jpeg_quality=HARD_JPEG_QUALITY,
        effects=SceneEffects.hard() if effects is None else effects,
    )
    plan = plan_session(config)
    renderer = FrameRenderer(plan)
    truth = plan.truth.copy()
    n = len(truth)
    images = [jpeg_round_trip(renderer.color(i), HARD_JPEG_QUALITY) for i in range(n)]
    hints = [None] * n
    if fk_hints:
        projection = led_projection(plan)
        joints = truth[[f"joint_{i}" for i in range(1, 7)]].to_numpy()
        hints = [functools.partial(projection.pixel, tuple(q)) for q in joints]
    start = time.process_time()
    dets = (
        [detector(image, hint) for image, hint in zip(images, hints, strict=True)]
        if fk_hints
        else [detector(image) for image in images]
    )
    seconds = time.process_time() - start

    def column(name: str, default: object) -> np.ndarray:
        return np.array([getattr(d, name, default) for d in dets])

    checked = cross_frame_checks(
        column("u", np.nan),
        column("v", np.nan),
        column("found", False),
        truth["stamp_ns"].to_numpy(),
        params,
        column("alt_u", np.nan),
        column("alt_v", np.nan),
        column("occluded", False),
        column("alt_occluded", False),
    )
    found, u, v = checked.found, checked.u, checked.v
    # Depth at the detected pixel from the 16UC1 depth frame, as the locate stage computes it.
    dp = DepthParams()
    depth = np.full(n, np.nan)
    for i in np.flatnonzero(found & truth["depth_present"].to_numpy()):
        frame_mm = np.rint(renderer.depth(i) * 1000.0) / 1000.0
        depth[i] = depths_from_windows(frame_mm[None], 1.0, u[i : i + 1], v[i : i + 1], dp)[0][0]
    depth_ok = found & np.isfinite(depth)
    cam = camera_model(width, height)
    xyz = np.full((n, 3), np.nan)
    if depth_ok.any():
        xyz[depth_ok] = apply_transform(
            plan.camera.optical2world, optical_from_pixels(u[depth_ok], v[depth_ok], depth[depth_ok], cam)
        )
    chain = [plan.joint_names.index(name) for name in plan.robot.joint_names]
    joints, _gap, joints_ok = interpolate_joints(
        plan.joint_stamp_ns,
        plan.joint_position[:, chain],
        truth["stamp_ns"].to_numpy(),
        0.1,
        method="local_quadratic",
    )
    fk = forward_pose(plan.robot, np.nan_to_num(joints))[:, :3]
    status = assign_status(found, depth_ok, joints_ok, xyz[:, 0], rmse_m(fk, xyz), x_range_m=1.0, allow_rmse_m=0.025)
    truth_xyz = truth[["led_world_x", "led_world_y", "led_world_z"]].to_numpy()
    room = renderer.room
    edge = np.zeros(n, dtype=bool)
    if room is not None:
        level = room.sum(axis=2)
        step = np.maximum(
            np.abs(np.diff(level, axis=0, prepend=level[:1])), np.abs(np.diff(level, axis=1, prepend=level[:, :1]))
        )
        iu = np.clip(np.rint(truth["led_u"].to_numpy()).astype(int), 0, width - 1)
        iv = np.clip(np.rint(truth["led_v"].to_numpy()).astype(int), 0, height - 1)
        r = EDGE_REACH_PX
        padded = np.pad(step, r)
        for i in range(n):
            edge[i] = padded[iv[i] : iv[i] + 2 * r + 1, iu[i] : iu[i] + 2 * r + 1].max() >= EDGE_STEP
    out = truth.assign(
        found=found,
        u=u,
        v=v,
        occluded=checked.occluded,
        jump=checked.jump,
        static_false=checked.static_false,
        px_err=np.hypot(u - truth["led_u"].to_numpy(), v - truth["led_v"].to_numpy()),
        xyz_err_mm=np.linalg.norm(xyz - truth_xyz, axis=1) * 1000.0,
        status=status,
        edge=edge & truth["led_visible"].to_numpy(),
        reflection_taken=found
        & truth["reflection_visible"].to_numpy()
        & (np.hypot(u - truth["reflection_u"].to_numpy(), v - truth["reflection_v"].to_numpy()) < 4.0),
    )
    return pd.DataFrame(out), seconds


def hard_figures(frames) -> dict[str, float]:
    """The issue's figures over hard-scene frames (see :func:`hard_scene`), per effect."""
    visible = frames["led_visible"]
    occluded = frames["occluded_fraction"] > 0
    clear = visible & ~occluded & frames["found"]
    gain = frames["exposure_gain"]

    def px(mask, q):
        err = frames.loc[mask & frames["found"], "px_err"]
        return float(np.percentile(err, q)) if len(err) else float("nan")

    xyz_ok = clear & frames["xyz_err_mm"].notna() & (frames["expected_status"] != "depth_invalid")
    xyz = frames.loc[xyz_ok, "xyz_err_mm"]
    m = frames[~frames["near_gate"]]
    out: dict[str, float] = {
        "frames": float(len(frames)),
        "px_median": px(clear, 50),
        "px_p95": px(clear, 95),
        "xyz_median_mm": float(np.median(xyz)),
        "xyz_p95_mm": float(np.percentile(xyz, 95)),
        "reflection_frames": float(frames["reflection_visible"].sum()),
        "reflection_hidden_led_frames": float((frames["reflection_visible"] & ~visible).sum()),
        "reflection_taken": float(frames["reflection_taken"].sum()),
        "occluded_frames": float(occluded.sum()),
        # flagged led_occluded, or hidden so far that the frame is led_not_found (both documented outcomes)
        "occluded_flagged_share": float((frames["occluded"] | ~frames["found"])[occluded].mean())
        if occluded.any()
        else 1.0,
        "occluded_not_found": float((occluded & ~frames["found"]).sum()),
        "occluded_px_median": px(occluded & visible, 50),
        "unoccluded_flagged": float((frames["occluded"] & ~occluded).sum()),
        "blur_frames": float((clear & (frames["blur_px"] >= 1.0)).sum()),
        "blur_px_p95": px(clear & (frames["blur_px"] >= 1.0), 95),
        "exposure_low_px_p95": px(clear & (gain <= 0.7), 95),
        "exposure_high_px_p95": px(clear & (gain >= 1.3), 95),
        "exposure_recall": float(frames.loc[visible & ((gain <= 0.7) | (gain >= 1.3)), "found"].mean()),
        "edge_frames": float((clear & frames["edge"]).sum()),
        "edge_px_p95": px(clear & frames["edge"], 95),
        "static_false_rejected": float(frames["static_false"].sum()),
        "false_led_on_hidden": float((~visible & frames["found"]).sum()),
        "jumps": float(frames["jump"].sum()),
        "accepted_precision": float((m.loc[m["status"] == "accepted", "expected_status"] == "accepted").mean()),
    }
    for reason in ("led_not_found", "depth_invalid", "no_joint_state", "rmse_above_gate", "accepted"):
        rows = m["expected_status"] == reason
        out[f"recall_{reason}"] = float((m.loc[rows, "status"] == reason).mean()) if rows.any() else float("nan")
    return out
