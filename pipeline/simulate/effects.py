"""Hard-scene effects of a simulated session: what a lab camera records beyond a perfect LED in a dark room.

Each effect is an option of :class:`SceneEffects` (all off by default: the clean scene, rendered by
``render.draw_scene`` exactly as before). With any effect on, a frame is rendered as *radiance*: a static
textured room with a brighter table plane, the LED as an emitter whose radiance may exceed the sensor's
saturation (a clipped, blooming core; a halo that grows with exposure), averaged over sub-exposure
positions of the true trajectory (motion blur), its mirror image in the table (dimmer, blurrier, never
saturated by itself), a dark gripper-jaw edge over part of it, all times a smooth auto-exposure gain, plus
sensor noise, then clipped to 8 bits. What each frame got is recorded in the truth table: gain, blur length,
reflection position, occluded fraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline.simulate.camera import SimCamera
from pipeline.simulate.render import _CORE_RGB, _HALO_RGB, _HALO_SCALE, _led_profiles, _radius_grid, _window

# Sub-exposure positions per frame when motion blur is on (the LED is averaged over them).
BLUR_SAMPLES = 7
# The reflection is this much wider than the LED (a glossy, not mirror-flat, table).
REFLECTION_SPREAD = 1.8
# The gripper jaw: a dark half-plane over the LED, limited to a disk of this radius (px at 640 wide).
JAW_RADIUS_PX = 16.0
JAW_RGB = np.array([5.0, 5.0, 6.0])
TABLE_RGB = np.array([1.0, 0.97, 0.93])  # a neutral grey table, scaled by ``table_brightness``


@dataclass(frozen=True)
class SceneEffects:
    """Options of the hard scene; the defaults are the clean scene.

    ``texture``: amplitude (0-255) of a static textured room (smooth variation and sharp-edged panels);
    ``table_brightness``: the table plane's brightness (0-255, 0: no table); ``led_radiance``: the LED's
    radiance in units of the sensor's saturation (>1: clipped, blooming core); ``exposure_gain``: the range
    of a smooth auto-exposure gain (None: 1); ``exposure_s``: exposure time centred on the stamp (motion
    blur; 0: none); ``reflection``: the table's reflectance for the LED's mirror image (0: none);
    ``occlusion_fraction``: share of frames with a dark jaw edge over part of the LED;
    ``encoder_noise_rad``: Gaussian noise on the reported joints (before quantisation);
    ``n_glint_on_red``: static false LEDs (a white glint on a dull red object).
    """

    texture: float = 0.0
    table_brightness: float = 0.0
    led_radiance: float = 1.0
    exposure_gain: tuple[float, float] | None = None
    exposure_s: float = 0.0
    reflection: float = 0.0
    occlusion_fraction: float = 0.0
    occluded_range: tuple[float, float] = (0.15, 0.5)
    encoder_noise_rad: float = 0.0
    n_glint_on_red: int = 0

    def __post_init__(self) -> None:
        problems = []
        if self.texture < 0 or self.table_brightness < 0:
            problems.append("texture and table_brightness must be >= 0")
        if not self.led_radiance > 0:
            problems.append("led_radiance must be > 0")
        if self.exposure_gain is not None and not 0 < self.exposure_gain[0] <= self.exposure_gain[1]:
            problems.append("exposure_gain must be (low, high) with 0 < low <= high")
        if self.exposure_s < 0 or self.reflection < 0 or self.encoder_noise_rad < 0:
            problems.append("exposure_s, reflection and encoder_noise_rad must be >= 0")
        if not 0 <= self.occlusion_fraction < 1:
            problems.append("occlusion_fraction must be in [0, 1)")
        if not 0 < self.occluded_range[0] <= self.occluded_range[1] < 1:
            problems.append("occluded_range must be (low, high) inside (0, 1)")
        if self.n_glint_on_red < 0:
            problems.append("n_glint_on_red must be >= 0")
        if problems:
            raise ValueError("invalid scene effects: " + "; ".join(problems))

    @property
    def rendered(self) -> bool:
        """True when frames need the radiance renderer (any effect on the image)."""
        return (
            self.texture > 0
            or self.table_brightness > 0
            or self.led_radiance != 1.0
            or self.exposure_gain is not None
            or self.exposure_s > 0
            or self.reflection > 0
            or self.occlusion_fraction > 0
        )

    @classmethod
    def hard(cls) -> SceneEffects:
        """Every effect at a lab's level (what the hard-scene tests and benchmark use)."""
        return cls(
            texture=12.0,
            table_brightness=45.0,
            led_radiance=3.0,
            exposure_gain=(0.5, 1.5),
            exposure_s=0.02,
            reflection=0.12,
            occlusion_fraction=0.08,
            encoder_noise_rad=0.0005,
            n_glint_on_red=1,
        )


def smooth_gain(t_s: NDArray[np.float64], bounds: tuple[float, float] | None, rng: np.random.Generator) -> NDArray:
    """Auto-exposure gain per frame: two slow sinusoids (periods 1.2-6 s) spanning ``bounds``."""
    if bounds is None:
        return np.ones(len(t_s))
    low, high = bounds
    p1, p2 = rng.uniform(3.0, 6.0), rng.uniform(1.2, 2.5)
    f1, f2 = rng.uniform(0, 2 * np.pi, 2)
    wave = 0.65 * np.sin(2 * np.pi * t_s / p1 + f1) + 0.35 * np.sin(2 * np.pi * t_s / p2 + f2)
    return np.clip(0.5 * (low + high) + 0.5 * (high - low) * wave, low, high)


def textured_room(
    width: int, height: int, background: float, texture: float, rng: np.random.Generator
) -> NDArray[np.float32]:
    """A static room (HxWx3 float32, 0-255 at gain 1): smooth variation plus sharp-edged panels."""
    base = np.full((height, width, 3), background, np.float32)
    if texture <= 0:
        return base
    coarse = rng.standard_normal((6, 8)).astype(np.float32)
    smooth = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    base += (0.5 * texture * smooth)[..., None]
    scale = width / 640.0
    for _ in range(10):
        w, h = rng.uniform(40, 220) * scale, rng.uniform(30, 160) * scale
        u0, v0 = rng.uniform(-w / 2, width), rng.uniform(-h / 2, height)
        tint = np.array([1.0, rng.uniform(0.85, 1.0), rng.uniform(0.75, 1.0)], np.float32)
        level = rng.uniform(-0.6, 2.5) * texture
        u_a, u_b = int(max(u0, 0)), int(min(u0 + w, width))
        v_a, v_b = int(max(v0, 0)), int(min(v0 + h, height))
        base[v_a:v_b, u_a:u_b] += level * tint
    return np.maximum(base, 0.0)


def table_coverage(camera: SimCamera, table_z: float, far_x: float) -> NDArray[np.float32]:
    """Share [H, W] of each pixel that sees the table top (the plane z = ``table_z`` with x < ``far_x``)."""
    k_inv = np.linalg.inv(camera.K)
    cols, rows = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    rays = np.stack([cols, rows, np.ones_like(cols)], -1) @ k_inv.T
    o2w = camera.optical2world
    dirs = rays @ o2w[:3, :3].T
    origin = o2w[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (table_z - origin[2]) / dirs[..., 2]
    x = origin[0] + t * dirs[..., 0]
    down = (dirs[..., 2] < 0) & (t > 0)
    step = np.abs(np.gradient(np.where(down, x, 0.0), axis=0)) + 1e-6
    cover = np.clip((far_x - x) / step + 0.5, 0.0, 1.0)
    return np.where(down, cover, 0.0).astype(np.float32)


def led_emission_patch(
    bounds: tuple[int, int, int, int], positions: NDArray[np.float64], radius_px: float, radiance: float
) -> NDArray[np.float64]:
    """The LED's light [h, w, 3] (0-255 at gain 1) averaged over sub-exposure ``positions`` [K, 2]."""
    u0, u1, v0, v1 = bounds
    red = np.zeros((v1 - v0, u1 - u0))  # pixel-area mean of the halo's visible share, over positions
    white = np.zeros((v1 - v0, u1 - u0))  # ... and of the core
    for u, v in positions:
        core, halo = _led_profiles(_radius_grid(bounds, float(u), float(v)), radius_px)
        red += (halo * (1.0 - core)).mean(axis=2)
        white += core.mean(axis=2)
    scale = radiance / len(positions)
    return (red * scale)[..., None] * _HALO_RGB + (white * scale)[..., None] * _CORE_RGB


def emission_bounds(
    width: int, height: int, positions: NDArray[np.float64], radius_px: float
) -> tuple[int, int, int, int] | None:
    """Pixel bounds covering the LED's halo at every sub-exposure position."""
    half = int(np.ceil(3.5 * _HALO_SCALE * radius_px))
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    span = int(np.ceil(max(hi[0] - lo[0], hi[1] - lo[1]) / 2.0))
    centre = (lo + hi) / 2.0
    return _window(width, height, float(centre[0]), float(centre[1]), half + span + 1)


def jaw_cover(
    bounds: tuple[int, int, int, int], centre: tuple[float, float], angle: float, offset_px: float, reach_px: float
) -> NDArray[np.float64]:
    """Per-pixel coverage [h, w] of the jaw: the half-plane (p - c).n > offset, within ``reach_px`` of c."""
    u0, u1, v0, v1 = bounds
    cols = np.arange(u0, u1, dtype=np.float64)[None, :] - centre[0]
    rows = np.arange(v0, v1, dtype=np.float64)[:, None] - centre[1]
    along = cols * math.cos(angle) + rows * math.sin(angle)
    edge = np.clip(along - offset_px + 0.5, 0.0, 1.0)  # a pixel-wide anti-aliased edge
    disk = np.clip(reach_px + 0.5 - np.hypot(cols, rows), 0.0, 1.0)
    return edge * disk


def jaw_offset_for(fraction: float, radius_px: float, angle: float) -> float:
    """The jaw edge's offset (px) from the LED centre that hides about ``fraction`` of the LED's light."""
    bounds = (-40, 41, -40, 41)
    core, halo = _led_profiles(_radius_grid(bounds, 0.0, 0.0), radius_px)
    weight = (halo * (1.0 - core) * _HALO_RGB.sum() + core * _CORE_RGB.sum()).mean(axis=2)
    cols = np.arange(-40, 41, dtype=np.float64)[None, :]
    rows = np.arange(-40, 41, dtype=np.float64)[:, None]
    along = (cols * math.cos(angle) + rows * math.sin(angle)).ravel()
    order = np.argsort(-along)
    hidden = np.cumsum(weight.ravel()[order]) / weight.sum()
    return float(along[order][min(np.searchsorted(hidden, fraction), len(order) - 1)])
