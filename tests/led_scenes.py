"""Rendered LED scenes for the detector and depth tests, drawn by the simulator's renderer.

Frames are composed the way a simulated session composes them (``pipeline.simulate.render``: a cached
noise field, then ``draw_scene``), which is ~10x faster than ``render_color`` drawing fresh noise per
frame; a few tests call ``render_color`` itself too.
"""

from __future__ import annotations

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
    ) -> np.ndarray:
        frame = draw_scene(self._noise.next(rng), led_uv, led_radius_px=radius_px, distractors=distractors)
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
