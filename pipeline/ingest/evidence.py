"""What is kept of each color frame: a crop at the LED and a thumbnail (for the QA contact sheet) and the
depth window around the LED (for the locate stage).

Cut on the image pool while the frame is decoded (the frame itself is not kept), so that the report can
show the evidence for whichever frames it picks after gating. The report picks its frames only after
gating, from every status, so every frame keeps a thumbnail; to keep memory flat with the recording's
length it is kept JPEG-encoded (about 1 kB instead of 14 kB a frame at 640x480) and decoded only when read
(:class:`StoredFrameEvidence`), i.e. for the few frames the contact sheet shows.

Once a recording's ingest output is on disk (the run's cache, DVC's data/ingest/), its evidence stays there:
:class:`EvidenceOnDisk` reads it for the frames the contact sheet shows, and nothing else of it is held while
the batch is calibrated, split and reported (about 6 kB a frame of bytes, and the allocator's slack of reading
them back: 50-70 MB at 120 s of 640x480).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.io.store import EVIDENCE_COLUMNS  # noqa: F401 (the columns of what is kept here)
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
# What a frame's evidence is made of (frame_evidence, EvidenceOnDisk.pick).
_EVIDENCE_SOURCE = ("frame_index", "crop", "led_u", "led_v", "depth_window", "window_u0", "window_v0", "thumbnail")
EVIDENCE_BATCH_ROWS = 256  # rows per batch when evidence is read from disk (a few MB at most in memory)

log = logging.getLogger(__name__)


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


def encode_crop(crop: np.ndarray) -> bytes:
    """A crop as the JPEG bytes ingest keeps, as for thumbnails (about 1.2 kB instead of 3 kB a frame: what
    every frame keeps grows with the recording's length)."""
    return encode_thumbnail(crop)


def decode_crop(blob: bytes) -> np.ndarray:
    """A kept crop (JPEG, or the raw pixels earlier hand-offs hold) as CROP_PX x CROP_PX x 3 RGB; black when
    it cannot be decoded."""
    image = decode_thumbnail(blob, (CROP_PX, CROP_PX, 3))
    return image if image is not None else np.zeros((CROP_PX, CROP_PX, 3), np.uint8)


def encode_thumbnail(thumbnail: np.ndarray) -> bytes:
    """A HxWx3 RGB thumbnail (or crop) as the JPEG bytes ingest keeps (see THUMBNAIL_JPEG_QUALITY)."""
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
    """A :class:`~pipeline.records.FrameEvidence` whose thumbnail and crop are kept as ingest keeps them and
    decoded each time they are read: give ``thumbnail`` as ``(blob, shape)`` (see :func:`decode_thumbnail`) and
    ``crop`` as the kept bytes (see :func:`decode_crop`), or either as an array (or None) as for FrameEvidence.
    Readers see RGB arrays either way; a recording's evidence for every frame then costs about 2.5 kB a frame
    instead of 17."""

    __slots__ = ()

    @property  # type: ignore[override]
    def crop(self) -> np.ndarray:
        value = self.__dict__["_crop"]
        if isinstance(value, bytes | memoryview):
            return decode_crop(value)
        return value

    @crop.setter
    def crop(self, value: np.ndarray | bytes) -> None:  # only the dataclass __init__ gets here (see thumbnail)
        self.__dict__["_crop"] = value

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


def frame_evidence(ing: IngestResult) -> Mapping[int, FrameEvidence]:
    """Crop, thumbnail and depth window of every frame: views on the ingest bytes when ``ing.frames`` holds
    them (nothing is copied; each thumbnail is decoded only when read), else (``ing.evidence_file``: the table
    was read without them) an :class:`EvidenceOnDisk` that reads them from that file when asked."""
    frames = ing.frames
    width, height = (ing.camera.width, ing.camera.height) if ing.camera else (0, 0)
    thumb_shape = tuple(ing.thumbnail_shape)
    if "crop" not in frames.columns and ing.evidence_file:
        indices = np.asarray(np.ma.getdata(frames["frame_index"]), dtype=np.int64).tolist()
        return EvidenceOnDisk(ing.evidence_file, indices, width, height, thumb_shape)
    return _evidence_rows({c: np.asarray(frames[c]) for c in _EVIDENCE_SOURCE if c in frames.columns},
                          len(frames), width, height, thumb_shape)  # fmt: skip


def _evidence_rows(
    cols: Mapping[str, Any],
    n: int,
    width: int,
    height: int,
    thumb_shape: tuple[int, ...],
    wanted: set[int] | None = None,
) -> dict[int, FrameEvidence]:
    """Evidence by frame index from the frames table's columns (``wanted``: only those frames); a frame without
    a crop has none."""
    has_thumbs = "thumbnail" in cols and len(thumb_shape) == 3
    thumbs = cols["thumbnail"] if has_thumbs else [b""] * n
    u0s, v0s = cols["window_u0"], cols["window_v0"]
    out: dict[int, FrameEvidence] = {}
    rows = zip(*(cols[c] for c in ("frame_index", "crop", "led_u", "led_v", "depth_window")), strict=True)
    for i, (idx, crop, u, v, window) in enumerate(rows):
        if not crop or (wanted is not None and int(idx) not in wanted):
            continue
        thumb = thumbs[i]
        out[int(idx)] = StoredFrameEvidence(  # the thumbnail stays as ingest keeps it (JPEG) until read
            crop=crop,  # decoded when read
            crop_origin=crop_origin(width, height, float(u), float(v), CROP_PX),
            thumbnail=(thumb, thumb_shape) if thumb else None,
            thumbnail_scale=THUMBNAIL_SCALE,
            depth_window_m=window_array(window) if window else None,
            window_origin=(int(u0s[i]), int(v0s[i])),
        )
    return out


class EvidenceOnDisk(Mapping[int, FrameEvidence]):
    """A recording's frame evidence left in its ingest frames table on disk (``path``): :meth:`pick` reads the
    frames asked for, a few hundred rows at a time, and keeps only theirs. As a mapping, its keys are every
    frame of the table; reading one frame, or all of them (``items``), reads the file once.

    A file that can no longer be read (a cache entry removed meanwhile) gives no evidence, with a warning: the
    report then shows those frames without their images."""

    def __init__(
        self, path: str | Path, frame_indices: Iterable[int], width: int, height: int, thumbnail_shape: tuple[int, ...]
    ) -> None:
        self.path = Path(path)
        self._keys = sorted({int(i) for i in frame_indices})
        self._keyset = set(self._keys)
        self._camera = (int(width), int(height))
        self._thumb_shape = tuple(thumbnail_shape)

    def __getitem__(self, frame: int) -> FrameEvidence:
        found = self.pick([frame]) if frame in self._keyset else {}
        if frame not in found:
            raise KeyError(frame)
        return found[frame]

    def __iter__(self) -> Iterator[int]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, frame: object) -> bool:
        return frame in self._keyset

    def items(self):  # type: ignore[override]  # one read of the file, not one per frame
        return self.pick(self._keys).items()

    def values(self):  # type: ignore[override]
        return self.pick(self._keys).values()

    def pick(self, frames: Iterable[int]) -> dict[int, FrameEvidence]:
        """The evidence of ``frames`` (those of this recording that have a crop), its bytes copied out of the
        batches read, so that nothing else of the file stays in memory."""
        wanted = {int(f) for f in frames} & self._keyset
        if not wanted:
            return {}
        import pyarrow as pa
        import pyarrow.parquet as pq

        from pipeline.io.frame import column_numpy

        width, height = self._camera
        out: dict[int, FrameEvidence] = {}
        try:
            with pq.ParquetFile(self.path) as parquet:
                names = [c for c in _EVIDENCE_SOURCE if c in parquet.schema_arrow.names]
                for batch in parquet.iter_batches(batch_size=EVIDENCE_BATCH_ROWS, columns=names):
                    cols = {c: column_numpy(batch.column(c)) for c in names}
                    out.update(_evidence_rows(cols, batch.num_rows, width, height, self._thumb_shape, wanted))
                    if len(out) == len(wanted):  # every frame asked for found: the rest is not read
                        break
        except (OSError, pa.ArrowException) as err:
            log.warning("%s: frame evidence cannot be read (%s): the report shows its frames without images",
                        self.path, err)  # fmt: skip
            return {}
        return out


class BatchEvidence(Mapping[tuple[str, int], FrameEvidence]):
    """Every recording's frame evidence by (recording, frame index), as the report asks for it: :meth:`pick`
    reads each recording's frames once (from disk where they are there, see :class:`EvidenceOnDisk`)."""

    def __init__(self, by_recording: Mapping[str, Mapping[int, FrameEvidence]]) -> None:
        self._by_recording = dict(by_recording)

    def __getitem__(self, key: tuple[str, int]) -> FrameEvidence:
        recording, frame = key
        try:
            return self._by_recording[recording][frame]
        except KeyError:
            raise KeyError(key) from None

    def __iter__(self) -> Iterator[tuple[str, int]]:
        return ((rec, i) for rec, ev in self._by_recording.items() for i in ev)

    def __len__(self) -> int:
        return sum(len(ev) for ev in self._by_recording.values())

    def __contains__(self, key: object) -> bool:
        if not (isinstance(key, tuple) and len(key) == 2):
            return False
        ev = self._by_recording.get(key[0])  # type: ignore[call-overload]
        return ev is not None and key[1] in ev

    def pick(self, keys: Iterable[tuple[str, int]]) -> dict[tuple[str, int], FrameEvidence]:
        """The evidence of ``keys`` that have any, in the order given."""
        keys = list(keys)
        frames: dict[str, list[int]] = {}
        for rec, frame in keys:
            frames.setdefault(rec, []).append(int(frame))
        found: dict[tuple[str, int], FrameEvidence] = {}
        for rec, wanted in frames.items():
            ev = self._by_recording.get(rec)
            if ev is None:
                continue
            got = ev.pick(wanted) if isinstance(ev, EvidenceOnDisk) else {f: ev[f] for f in wanted if f in ev}
            found.update({(rec, f): e for f, e in got.items()})
        return {(rec, int(f)): found[(rec, int(f))] for rec, f in keys if (rec, int(f)) in found}


def pick_evidence(
    evidence: Mapping[tuple[str, int], FrameEvidence], keys: Iterable[tuple[str, int]]
) -> dict[tuple[str, int], FrameEvidence]:
    """The evidence of ``keys`` that ``evidence`` has (read once per recording where it is on disk)."""
    if isinstance(evidence, BatchEvidence):
        return evidence.pick(keys)
    return {k: evidence[k] for k in keys if k in evidence}
