"""Synthetic RealSense-like frames: a dark noisy room with a red LED, and its aligned depth.

Pixel convention: integer coordinates are pixel centres (``u`` = column, ``v`` = row), as OpenCV
and CameraInfo K use. The LED is a radially symmetric profile (a saturated near-white core inside a
red halo) supersampled at its exact sub-pixel projection, so the intensity centroid of the blob is
the true pixel (well within 0.1 px after quantisation and noise, away from the border).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

DISTRACTOR_KINDS = ("dull_red", "glint", "glint_on_red")

# Sub-samples per pixel side when integrating a profile over a pixel's area.
SUPERSAMPLE = 5
# LED colour model (RGB, 0-255): the core is near-white, the halo red.
_CORE_RGB = np.array([255.0, 247.0, 240.0])
_HALO_RGB = np.array([235.0, 30.0, 24.0])
_HALO_SCALE = 1.6  # halo Gaussian sigma = this * led_radius_px
_DULL_RED_RGB = np.array([118.0, 26.0, 22.0])
_GLINT_RGB = np.array([255.0, 255.0, 255.0])
# Background: a faint warm vertical gradient added to ``background``.
_GRADIENT_RGB = np.array([7.0, 5.0, 4.0])


@dataclass(frozen=True)
class Distractor:
    """Something in the room a detector could mistake for the LED.

    ``dull_red``: a red object that is not bright (no saturated core). ``glint``: a small white
    specular highlight with no red halo. ``glint_on_red``: a glint on a dull red object of ``radius_px``
    (a white core in a red ring: a static false LED that only checks across frames can reject).
    """

    kind: str
    u: float
    v: float
    radius_px: float

    def __post_init__(self) -> None:
        if self.kind not in DISTRACTOR_KINDS:
            raise ValueError(f"distractor kind must be one of {DISTRACTOR_KINDS}, got {self.kind!r}")
        if not self.radius_px > 0:
            raise ValueError(f"distractor radius_px must be > 0, got {self.radius_px}")


def _subpixel_offsets() -> NDArray[np.float64]:
    return (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5


def _window(width: int, height: int, u: float, v: float, half: int) -> tuple[int, int, int, int] | None:
    """Integer pixel bounds [u0, u1) x [v0, v1) of a window of half-size ``half`` around (u, v), clipped."""
    u0, v0 = max(int(np.floor(u)) - half, 0), max(int(np.floor(v)) - half, 0)
    u1, v1 = min(int(np.floor(u)) + half + 2, width), min(int(np.floor(v)) + half + 2, height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _radius_grid(bounds: tuple[int, int, int, int], u: float, v: float) -> NDArray[np.float64]:
    """Distances [h, w, S*S] from (u, v) of every sub-sample of every pixel in ``bounds``."""
    u0, u1, v0, v1 = bounds
    off = _subpixel_offsets()
    du = np.arange(u0, u1)[:, None] + off[None, :] - u  # [w, S]
    dv = np.arange(v0, v1)[:, None] + off[None, :] - v  # [h, S]
    r = np.sqrt(dv[:, None, :, None] ** 2 + du[None, :, None, :] ** 2)  # [h, w, S, S]
    return r.reshape(v1 - v0, u1 - u0, SUPERSAMPLE * SUPERSAMPLE)


def _led_profiles(r: NDArray[np.float64], radius_px: float) -> tuple[NDArray, NDArray]:
    """Core and halo coverage in [0, 1] at distances r (px): a flat-topped core and a Gaussian halo."""
    core = np.clip(1.8 * np.exp(-0.5 * (r / (0.75 * radius_px)) ** 2), 0.0, 1.0)
    halo = np.exp(-0.5 * (r / (_HALO_SCALE * radius_px)) ** 2)
    return core, halo


def _write_patch(image: NDArray, bounds: tuple[int, int, int, int], patch: NDArray[np.float64]) -> None:
    u0, u1, v0, v1 = bounds
    if np.issubdtype(image.dtype, np.integer):
        info = np.iinfo(image.dtype)
        image[v0:v1, u0:u1] = np.clip(np.rint(patch), info.min, info.max).astype(image.dtype)
    else:
        image[v0:v1, u0:u1] = patch.astype(image.dtype)


def _blend_led(image: NDArray, u: float, v: float, radius_px: float) -> None:
    """Composite the LED (pixel-area integrated) onto an HxWx3 image (float or uint8) in place."""
    height, width = image.shape[:2]
    half = int(np.ceil(3.5 * _HALO_SCALE * radius_px))
    bounds = _window(width, height, u, v, half)
    if bounds is None:
        return
    core, halo = _led_profiles(_radius_grid(bounds, u, v), radius_px)
    u0, u1, v0, v1 = bounds
    patch = image[v0:v1, u0:u1].astype(np.float64)
    # Per sub-sample: the halo lights the scene red, the core covers it in near-white.
    lit = patch[:, :, None, :] * (1.0 - halo[..., None]) + halo[..., None] * _HALO_RGB
    lit = lit * (1.0 - core[..., None]) + core[..., None] * _CORE_RGB
    _write_patch(image, bounds, lit.mean(axis=2))


def _blend_cover(image: NDArray, bounds: tuple[int, int, int, int], cover: NDArray, rgb: NDArray) -> None:
    u0, u1, v0, v1 = bounds
    patch = image[v0:v1, u0:u1].astype(np.float64)
    _write_patch(image, bounds, patch * (1.0 - cover) + cover * rgb)


def _blend_disk(image: NDArray, u: float, v: float, radius_px: float, rgb: NDArray) -> None:
    """Composite a soft-edged disk of colour ``rgb`` onto the image in place."""
    height, width = image.shape[:2]
    bounds = _window(width, height, u, v, int(np.ceil(radius_px + 2)))
    if bounds is None:
        return
    r = _radius_grid(bounds, u, v)
    _blend_cover(image, bounds, np.clip(radius_px + 0.5 - r, 0.0, 1.0).mean(axis=2)[..., None], rgb)


def _blend_glint(image: NDArray, u: float, v: float, radius_px: float) -> None:
    height, width = image.shape[:2]
    bounds = _window(width, height, u, v, int(np.ceil(3 * radius_px + 1)))
    if bounds is None:
        return
    r = _radius_grid(bounds, u, v)
    cover = np.clip(1.5 * np.exp(-0.5 * (r / radius_px) ** 2), 0.0, 1.0).mean(axis=2)[..., None]
    _blend_cover(image, bounds, cover, _GLINT_RGB)


def background_color(
    width: int, height: int, rng: np.random.Generator, *, noise_sigma: float = 3.0, background: float = 14.0
) -> NDArray[np.float32]:
    """A dark noisy room: HxWx3 float32 (0-255 scale) with a faint vertical gradient and Gaussian noise."""
    noise = rng.standard_normal((height, width, 3), dtype=np.float32) * np.float32(noise_sigma)
    return color_base(width, height, background) + noise


def draw_scene(
    image: NDArray,
    led_uv: tuple[float, float] | None,
    *,
    led_radius_px: float = 2.5,
    distractors: Sequence[Distractor] = (),
) -> NDArray:
    """Draw distractors, then the LED, onto an HxWx3 image (float 0-255 or uint8) in place; returns it."""
    for d in distractors:
        if d.kind == "dull_red":
            _blend_disk(image, d.u, d.v, d.radius_px, _DULL_RED_RGB)
        elif d.kind == "glint_on_red":
            _blend_disk(image, d.u, d.v, d.radius_px, _DULL_RED_RGB)
            _blend_glint(image, d.u, d.v, max(0.3 * d.radius_px, 1.0))
        else:
            _blend_glint(image, d.u, d.v, d.radius_px)
    if led_uv is not None:
        _blend_led(image, float(led_uv[0]), float(led_uv[1]), led_radius_px)
    return image


def render_color(
    width: int,
    height: int,
    led_uv: tuple[float, float] | None,
    rng: np.random.Generator,
    *,
    led_radius_px: float = 2.5,
    distractors: Sequence[Distractor] = (),
    noise_sigma: float = 3.0,
    background: float = 14.0,
) -> NDArray[np.uint8]:
    """An HxWx3 uint8 RGB frame: dark noisy room, optional distractors, the LED at ``led_uv`` (or none)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    frame = background_color(width, height, rng, noise_sigma=noise_sigma, background=background)
    draw_scene(frame, led_uv, led_radius_px=led_radius_px, distractors=distractors)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


class NoiseFields:
    """Cached noise fields cut at a random offset per frame: noisy frames without a full-frame draw each.

    ``base`` (HxW or HxWx3) plus one of ``n_fields`` Gaussian fields of ``sigma``, shifted by up to
    ``margin_px`` in u and v; quantised once to ``dtype``. ``next(rng)`` returns a fresh writable copy.
    """

    def __init__(
        self,
        base: NDArray[np.float32],
        sigma: float,
        rng: np.random.Generator,
        *,
        n_fields: int = 3,
        margin_px: int = 32,
        dtype: np.dtype | type = np.float32,
    ) -> None:
        self.height, self.width = base.shape[:2]
        self.margin = margin_px
        pad = [(0, margin_px), (0, margin_px)] + [(0, 0)] * (base.ndim - 2)
        padded = np.pad(base, pad, mode="edge")
        self._fields = []
        for _ in range(n_fields):
            field = padded + rng.standard_normal(padded.shape, dtype=np.float32) * np.float32(sigma)
            if np.issubdtype(np.dtype(dtype), np.integer):
                info = np.iinfo(dtype)
                field = np.clip(np.rint(field), info.min, info.max)
            self._fields.append(field.astype(dtype))

    def next(self, rng: np.random.Generator) -> NDArray:
        k, du, dv = rng.integers(len(self._fields)), rng.integers(self.margin), rng.integers(self.margin)
        return self._fields[k][dv : dv + self.height, du : du + self.width].copy()


def color_base(width: int, height: int, background: float = 14.0) -> NDArray[np.float32]:
    """The noiseless dark room: HxWx3 float32 with a faint warm vertical gradient."""
    rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]
    base = background + rows * _GRADIENT_RGB.astype(np.float32)[None, None, :]
    return np.broadcast_to(base, (height, width, 3)).astype(np.float32)


def depth_base(width: int, height: int, background_m: float = 1.6) -> NDArray[np.float32]:
    """The far wall: HxW float32 metres, slightly tilted."""
    cols = np.arange(width, dtype=np.float32)[None, :]
    rows = np.arange(height, dtype=np.float32)[:, None]
    return (background_m + np.float32(0.05) * rows / max(height - 1, 1) - np.float32(0.03) * cols / width).astype(
        np.float32
    )


def draw_depth_patch(
    depth: NDArray[np.float32],
    led_uv: tuple[float, float] | None,
    led_depth_m: float,
    rng: np.random.Generator,
    *,
    patch_radius_px: float = 14.0,
    noise_m: float = 0.001,
    hole: bool = False,
    hole_radius_px: float = 5.0,
    slope_m_per_px: tuple[float, float] = (1.5e-4, -1.0e-4),
) -> NDArray[np.float32]:
    """Put the gripper surface (and optionally a depth hole) around the LED into a depth frame, in place."""
    if led_uv is None:
        return depth
    height, width = depth.shape
    u, v = float(led_uv[0]), float(led_uv[1])
    bounds = _window(width, height, u, v, int(np.ceil(max(patch_radius_px, hole_radius_px))) + 1)
    if bounds is None:
        return depth
    u0, u1, v0, v1 = bounds
    du = np.arange(u0, u1, dtype=np.float64)[None, :] - u
    dv = np.arange(v0, v1, dtype=np.float64)[:, None] - v
    r = np.hypot(du, dv)
    surface = led_depth_m + slope_m_per_px[0] * du + slope_m_per_px[1] * dv
    surface = surface + rng.standard_normal(surface.shape) * noise_m
    window = depth[v0:v1, u0:u1]
    inside = r <= patch_radius_px
    window[inside] = surface[inside].astype(np.float32)
    if hole:
        window[r <= hole_radius_px] = 0.0
    return depth


def render_depth(
    width: int,
    height: int,
    led_uv: tuple[float, float] | None,
    led_depth_m: float,
    rng: np.random.Generator,
    *,
    patch_radius_px: float = 14.0,
    noise_m: float = 0.001,
    hole: bool = False,
    background_m: float = 1.6,
    hole_radius_px: float = 5.0,
    slope_m_per_px: tuple[float, float] = (1.5e-4, -1.0e-4),
) -> NDArray[np.float32]:
    """An HxW float32 depth frame in metres (0.0 = invalid), aligned to color.

    Around the LED a disk of radius ``patch_radius_px`` is the gripper surface at ``led_depth_m``
    (tilted by ``slope_m_per_px`` per pixel in u, v, zero at the LED itself, plus noise ``noise_m``);
    the rest is a farther wall near ``background_m``. ``hole=True`` zeroes every pixel within
    ``hole_radius_px`` of the LED.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    depth = depth_base(width, height, background_m)
    depth += rng.standard_normal((height, width), dtype=np.float32) * np.float32(3.0 * noise_m)
    draw_depth_patch(
        depth,
        led_uv,
        led_depth_m,
        rng,
        patch_radius_px=patch_radius_px,
        noise_m=noise_m,
        hole=hole,
        hole_radius_px=hole_radius_px,
        slope_m_per_px=slope_m_per_px,
    )
    return np.maximum(depth, 0.0)


def led_blob_centroid(rgb: NDArray[np.uint8], led_uv: tuple[float, float], radius_px: float = 8) -> tuple[float, float]:
    """Intensity centroid (u, v) of the LED blob near ``led_uv`` (R+G+B minus the local background).

    An iterated windowed centroid: pixels within ``radius_px`` of the current estimate are weighted
    by intensity times a smooth radial window centred on that estimate, so truncating the halo does
    not pull the result towards the starting pixel. The background level is the median of a ring
    just outside the window; negative weights are kept so zero-mean noise does not bias it.
    """
    height, width = rgb.shape[:2]
    cu, cv = float(led_uv[0]), float(led_uv[1])
    ring_px = int(np.ceil(radius_px)) + 4
    iu, iv = round(cu), round(cv)
    u0, u1 = max(iu - ring_px, 0), min(iu + ring_px + 1, width)
    v0, v1 = max(iv - ring_px, 0), min(iv + ring_px + 1, height)
    patch = rgb[v0:v1, u0:u1].astype(np.float64).sum(axis=2)
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    r0 = np.hypot(uu - iu, vv - iv)
    ring = (r0 > radius_px + 1) & (r0 <= ring_px)
    level = float(np.median(patch[ring])) if ring.any() else 0.0
    signal = patch - level
    for _ in range(20):
        r = np.hypot(uu - cu, vv - cv)
        window = np.clip(1.0 - (r / radius_px) ** 2, 0.0, None) ** 2  # smooth, zero at radius_px
        weight = signal * window
        total = weight.sum()
        if total <= 0:
            raise ValueError(f"no blob above the background near {led_uv}")
        nu, nv = float((weight * uu).sum() / total), float((weight * vv).sum() / total)
        done = abs(nu - cu) < 1e-4 and abs(nv - cv) < 1e-4
        cu, cv = nu, nv
        if done:
            break
    return cu, cv
