"""What is kept of each color frame: a crop at the LED and a thumbnail (for the QA contact sheet) and the
depth window around the LED (for the locate stage).

Cut on the image pool while the frame is decoded (the frame itself is not kept), so that the report can
show the evidence for whichever frames it picks after gating. The report picks its frames only after
gating, from every status, so every frame keeps a thumbnail; to keep memory flat with the recording's
length it is kept JPEG-encoded (about 1 kB instead of 14 kB a frame at 640x480) and decoded only when read
(:class:`StoredFrameEvidence`), i.e. for the few frames the contact sheet shows.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.params import KEPT_WINDOW_HALF_PX
from pipeline.records import FrameEvidence, IngestResult

CROP_PX = 32  # side of the color crop kept per frame
WINDOW_HALF_PX = KEPT_WINDOW_HALF_PX  # depth window kept per frame: (2 * 8 + 1)^2 pixels around the LED
THUMBNAIL_SCALE = 0.125  # the whole frame, downscaled (640x480 -> 80x60, about 14 kB a frame raw)
# Thumbnails are kept as JPEG of this quality with full-resolution colour (4:4:4: the LED is a pixel or two
# of red at this size, which 4:2:0 chroma would smear): about 1.2 kB a frame at 80x60, 0.7 levels mean error.
THUMBNAIL_JPEG_QUALITY = 95
_JPEG_MAGIC = b"\xff\xd8"
THUMBNAIL_ROW_STEP = 2  # thumbnails average every 2nd row of the frame (see thumbnail_from_image)


def crop_origin(width: int, height: int, u_px: float, v_px: float, size_px: int = CROP_PX) -> tuple[int, int]:
    """Top-left pixel of the ``size_px`` crop centred on (u, v), or on the image centre when u/v are NaN."""
    if math.isfinite(u_px) and math.isfinite(v_px):
        cu, cv = round(u_px), round(v_px)
    else:
        cu, cv = width // 2, height // 2
    half = size_px // 2
    return cu - half, cv - half


def crop_from_image(rgb: np.ndarray, u_px: float, v_px: float, size_px: int = CROP_PX) -> np.ndarray:
    """A ``size_px`` square RGB crop whose centre pixel is the LED (or the image centre when u/v are NaN);
    pixels outside the image are black. A HxW mono frame gives its grey in all three channels (only the
    crop's pixels are copied, never the frame)."""
    if size_px < 1:
        raise ValueError(f"crop size must be >= 1 px, got {size_px}")
    height, width = rgb.shape[:2]
    left, top = crop_origin(width, height, u_px, v_px, size_px)
    out = np.zeros((size_px, size_px, 3), dtype=np.uint8)
    src_top, src_left = max(top, 0), max(left, 0)
    src_bottom, src_right = min(top + size_px, height), min(left + size_px, width)
    if src_bottom > src_top and src_right > src_left:
        patch = rgb[src_top:src_bottom, src_left:src_right]
        out[src_top - top : src_bottom - top, src_left - left : src_right - left] = (
            patch[:, :, None] if patch.ndim == 2 else patch
        )
    return out


def thumbnail_from_image(rgb: np.ndarray, scale: float = THUMBNAIL_SCALE) -> np.ndarray:
    """The whole frame downscaled by ``scale`` (area averaging, so a small bright LED stays visible), RGB;
    a HxW mono frame is downscaled first and only the small result gets three channels.

    Averaged over every THUMBNAIL_ROW_STEP-th row only when each thumbnail row still covers several of
    them (OpenCV reads the strided rows in place: half the pixels, half the time; for the display the
    difference is noise)."""
    height, width = rgb.shape[:2]
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    rows = rgb[::THUMBNAIL_ROW_STEP] if height >= 4 * THUMBNAIL_ROW_STEP * size[1] else rgb
    small = cv2.resize(rows, size, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_GRAY2RGB) if small.ndim == 2 else small


def encode_thumbnail(thumbnail: np.ndarray) -> bytes:
    """A HxWx3 RGB thumbnail as the JPEG bytes ingest keeps (see THUMBNAIL_JPEG_QUALITY)."""
    ok, buf = cv2.imencode(
        ".jpg",
        cv2.cvtColor(np.ascontiguousarray(thumbnail), cv2.COLOR_RGB2BGR),
        [
            cv2.IMWRITE_JPEG_QUALITY,
            THUMBNAIL_JPEG_QUALITY,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
        ],
    )
    if not ok:  # pragma: no cover - OpenCV encodes any 8-bit 3-channel image
        raise ValueError(f"cannot encode a {thumbnail.shape} thumbnail as JPEG")
    return buf.tobytes()


def decode_thumbnail(blob: bytes, shape: tuple[int, ...]) -> np.ndarray | None:
    """A kept thumbnail as a HxWx3 RGB array of ``shape``: JPEG (what ingest keeps) or the raw pixels (what
    earlier hand-offs hold); None when empty or not an image of that shape."""
    if not blob or len(shape) != 3:
        return None
    if len(blob) == shape[0] * shape[1] * shape[2] and bytes(blob[:2]) != _JPEG_MAGIC:
        return np.frombuffer(blob, dtype=np.uint8).reshape(shape)
    image = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.shape != tuple(shape):
        return None
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class StoredFrameEvidence(FrameEvidence):
    """A :class:`~pipeline.records.FrameEvidence` whose thumbnail is kept as ingest keeps it and decoded
    each time it is read: give ``thumbnail`` as ``(blob, shape)`` (see :func:`decode_thumbnail`) or as an
    array or None as for FrameEvidence. Readers see an RGB array (or None) either way; a recording's
    evidence for every frame then costs about 1 kB a frame for thumbnails instead of 14."""

    __slots__ = ()

    @property  # type: ignore[override]
    def thumbnail(self) -> np.ndarray | None:
        value = self.__dict__["_thumbnail"]
        if isinstance(value, tuple):
            return decode_thumbnail(*value)
        return value

    @thumbnail.setter
    def thumbnail(self, value: np.ndarray | tuple[bytes, tuple[int, ...]] | None) -> None:
        # Only the dataclass __init__ gets here (object.__setattr__); assignment afterwards is refused as on
        # any frozen FrameEvidence.
        self.__dict__["_thumbnail"] = value


def window_array(blob: bytes) -> np.ndarray:
    side = 2 * WINDOW_HALF_PX + 1
    if not blob:
        return np.empty((0, 0), np.float32)
    return np.frombuffer(blob, dtype=np.float32).reshape(side, side)


def frame_evidence(ing: IngestResult) -> dict[int, FrameEvidence]:
    """Crop, thumbnail and depth window of every frame (views on the ingest bytes: nothing is copied; each
    thumbnail is decoded only when read)."""
    frames = ing.frames
    thumb_shape = tuple(ing.thumbnail_shape)
    has_thumbs = "thumbnail" in frames.columns and len(thumb_shape) == 3
    width, height = (ing.camera.width, ing.camera.height) if ing.camera else (0, 0)
    out: dict[int, FrameEvidence] = {}
    cols = [np.asarray(frames[c]) for c in ("frame_index", "crop", "led_u", "led_v", "depth_window")]
    thumbs = np.asarray(frames["thumbnail"]) if has_thumbs else [b""] * len(frames)
    u0s = np.asarray(frames["window_u0"])
    v0s = np.asarray(frames["window_v0"])
    for i, (idx, crop, u, v, window) in enumerate(zip(*cols, strict=True)):
        if not crop:
            continue
        thumb = thumbs[i]
        out[int(idx)] = StoredFrameEvidence(  # the thumbnail stays as ingest keeps it (JPEG) until read
            crop=np.frombuffer(crop, dtype=np.uint8).reshape(CROP_PX, CROP_PX, 3),
            crop_origin=crop_origin(width, height, float(u), float(v), CROP_PX),
            thumbnail=(thumb, thumb_shape) if thumb else None,
            thumbnail_scale=THUMBNAIL_SCALE,
            depth_window_m=window_array(window) if window else None,
            window_origin=(int(u0s[i]), int(v0s[i])),
        )
    return out
