"""The simulated RealSense colour camera: pose in the world, D435-like intrinsics, plumb_bob projection."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from pipeline.geometry.transforms import (
    FloatArray,
    invert_transform,
    optical2link_transform,
    transform_from_xyz_rpy,
)


@dataclass(frozen=True)
class SimCamera:
    """A pinhole camera with optional plumb_bob distortion ``D = (k1, k2, p1, p2, k3)``.

    ``camera_link2world`` places camera_link (x forward, y left, z up); the optical frame is camera_link
    rotated by REP 103's optical rotation. Pixel (0, 0) is the centre of the top-left pixel.
    """

    width: int
    height: int
    K: FloatArray = field(repr=False)
    D: FloatArray = field(repr=False)
    camera_link2world: FloatArray = field(repr=False)

    @property
    def optical2world(self) -> FloatArray:
        return self.camera_link2world @ optical2link_transform()

    @property
    def world2optical(self) -> FloatArray:
        return invert_transform(self.optical2world)

    @property
    def P(self) -> FloatArray:
        """3x4 projection matrix of the (unrectified, monocular) camera: [K | 0]."""
        return np.hstack([self.K, np.zeros((3, 1))])

    def project(self, points_world: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixels [N, 2] (u, v) and optical depths [N] (m, along the optical axis) of world points [N, 3]."""
        pts = np.atleast_2d(np.asarray(points_world, dtype=np.float64))
        w2o = self.world2optical
        p_o = pts @ w2o[:3, :3].T + w2o[:3, 3]
        z = p_o[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = p_o[:, 0] / z, p_o[:, 1] / z
        k1, k2, p1, p2, k3 = (list(self.D) + [0.0] * 5)[:5]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        u = self.K[0, 0] * xd + self.K[0, 1] * yd + self.K[0, 2]
        v = self.K[1, 1] * yd + self.K[1, 2]
        return np.stack([u, v], axis=-1), z

    def in_view(self, uv: FloatArray, depth_m: FloatArray, margin_px: float, depth_range_m: tuple[float, float]):
        """Boolean [N]: in front within ``depth_range_m`` and inside the image by at least ``margin_px``."""
        u, v = uv[..., 0], uv[..., 1]
        return (
            (depth_m >= depth_range_m[0])
            & (depth_m <= depth_range_m[1])
            & (u >= margin_px)
            & (u <= self.width - 1 - margin_px)
            & (v >= margin_px)
            & (v <= self.height - 1 - margin_px)
        )


def d435_camera(
    width: int,
    height: int,
    camera_link_xyz: ArrayLike,
    camera_link_rpy: ArrayLike,
    distortion: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
) -> SimCamera:
    """RealSense D435-like colour intrinsics scaled to ``width``: fx = fy = 0.95 * width, principal point
    a couple of pixels off centre (as a factory calibration is)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    scale = width / 640.0
    fx = 0.95 * width
    fy = fx * 1.0008
    cx = (width - 1) / 2.0 + 2.6 * scale
    cy = (height - 1) / 2.0 + 1.9 * scale
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    D = np.asarray(distortion, dtype=np.float64)
    if D.shape != (5,):
        raise ValueError(f"distortion must be (k1, k2, p1, p2, k3), got shape {D.shape}")
    link2world = transform_from_xyz_rpy(np.asarray(camera_link_xyz, float), np.asarray(camera_link_rpy, float))
    return SimCamera(width=width, height=height, K=K, D=D, camera_link2world=link2world)
