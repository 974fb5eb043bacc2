"""What is kept of each color frame: a crop at the LED and a thumbnail (for the QA contact sheet) and the
depth window around the LED (for the locate stage).

Cut on the image pool while the frame is decoded (the frame itself is not kept), so that the report can
show the evidence for whichever frames it picks after gating.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.depth import KEPT_WINDOW_HALF_PX

CROP_PX = 32  # side of the color crop kept per frame
WINDOW_HALF_PX = KEPT_WINDOW_HALF_PX  # depth window kept per frame: (2 * 8 + 1)^2 pixels around the LED
THUMBNAIL_SCALE = 0.125  # the whole frame, downscaled (640x480 -> 80x60, about 14 kB a frame)


def crop_origin(width: int, height: int, u_px: float, v_px: float, size_px: int = CROP_PX) -> tuple[int, int]:
    """Top-left pixel of the ``size_px`` crop centred on (u, v), or on the image centre when u/v are NaN."""
    if math.isfinite(u_px) and math.isfinite(v_px):
        cu, cv = round(u_px), round(v_px)
    else:
        cu, cv = width // 2, height // 2
    half = size_px // 2
    return cu - half, cv - half


def crop_from_image(rgb: np.ndarray, u_px: float, v_px: float, size_px: int = CROP_PX) -> np.ndarray:
    """A ``size_px`` square crop whose centre pixel is the LED (or the image centre when u/v are NaN);
    pixels outside the image are black."""
    if size_px < 1:
        raise ValueError(f"crop size must be >= 1 px, got {size_px}")
    height, width = rgb.shape[:2]
    left, top = crop_origin(width, height, u_px, v_px, size_px)
    out = np.zeros((size_px, size_px, 3), dtype=np.uint8)
    src_top, src_left = max(top, 0), max(left, 0)
    src_bottom, src_right = min(top + size_px, height), min(left + size_px, width)
    if src_bottom > src_top and src_right > src_left:
        out[src_top - top : src_bottom - top, src_left - left : src_right - left] = rgb[
            src_top:src_bottom, src_left:src_right
        ]
    return out


def thumbnail_from_image(rgb: np.ndarray, scale: float = THUMBNAIL_SCALE) -> np.ndarray:
    """The whole frame downscaled by ``scale`` (area averaging, so a small bright LED stays visible)."""
    height, width = rgb.shape[:2]
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def window_array(blob: bytes) -> np.ndarray:
    side = 2 * WINDOW_HALF_PX + 1
    if not blob:
        return np.empty((0, 0), np.float32)
    return np.frombuffer(blob, dtype=np.float32).reshape(side, side)
