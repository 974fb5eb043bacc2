"""The contact sheet: per status a deterministic, spread sample of frames, each shown as the evidence behind its
status: the downscaled full frame with the detection (cyan circle, or "none") and the FK prediction projected
into the image (magenta cross), the crop around the detection, and for ``depth_invalid`` the depth window.

``select_contact_sheet_frames`` and ``crop_from_image`` are used by the stage that has the images.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.io.frame import Frame, as_frame, objects
from pipeline.io.summary import Camera
from pipeline.io.tables import STATUSES
from pipeline.records import FrameEvidence
from pipeline.report.common import (
    Block,
    Figure,
    column,
    figure_from_png,
    h3,
    na,
    num,
    numeric,
    p,
    status_class,
    text_column,
)
from pipeline.report.context import Context
from pipeline.report.figures import crop_png, depth_window_png, rgb_from_crop, thumbnail_png
from pipeline.report.sections import section
from pipeline.split.groups import factorize

CONTACT_SHEET_PER_STATUS = 14  # tiles per status; frames beyond this are left out (a seeded, spread choice)


@dataclass(frozen=True)
class Tile:
    status: str
    css: str  # status class
    images: tuple[Figure, ...]
    lines: tuple[str, ...]  # caption lines: recording · frame, stamp, status · RMSE
    notes: tuple[str, ...]  # what could not be shown, and why


def evidence_of(value: Any) -> FrameEvidence:
    """A FrameEvidence from either one or a bare crop array (what callers passed before FrameEvidence)."""
    if isinstance(value, FrameEvidence):
        return value
    return FrameEvidence(crop=np.asarray(value))


def world_to_pixels(camera: Camera | Mapping[str, Any], xyz_world: np.ndarray) -> np.ndarray | None:
    """Project world points [N, 3] into the color image (pixels [N, 2], NaN behind the camera) with the summary's
    camera entry (K, D, distortion_model, optical2world; its JSON form read tolerantly); None when unusable."""
    if not isinstance(camera, Camera):
        camera = Camera.from_dict(camera, strict=False)
    try:
        k = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
        optical2world = np.asarray(camera.optical2world, dtype=np.float64).reshape(4, 4)
        d = np.asarray(camera.D or [], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return None
    if not (np.isfinite(k).all() and np.isfinite(optical2world).all() and np.isfinite(d).all()):
        return None
    world2optical = np.linalg.inv(optical2world)
    points = np.asarray(xyz_world, dtype=np.float64).reshape(-1, 3)
    optical = points @ world2optical[:3, :3].T + world2optical[:3, 3]
    out = np.full((len(points), 2), np.nan)
    front = np.isfinite(optical).all(axis=1) & (optical[:, 2] > 1e-6)
    if not front.any():
        return out
    model = str(camera.distortion_model or "plumb_bob").lower()
    points_3d = optical[front].reshape(-1, 1, 3)
    if d.size and np.any(d != 0) and model in ("equidistant", "fisheye"):
        projected, _ = cv2.fisheye.projectPoints(points_3d, np.zeros(3), np.zeros(3), k, d[:4].reshape(4, 1))
        out[front] = projected.reshape(-1, 2)
    elif d.size and np.any(d != 0):
        projected, _ = cv2.projectPoints(points_3d, np.zeros(3), np.zeros(3), k, d)
        out[front] = projected.reshape(-1, 2)
    else:
        xy = optical[front, :2] / optical[front, 2:3]
        out[front] = xy @ k[:2, :2].T + k[:2, 2]
    return out


def _to_thumbnail(uv: tuple[float, float], scale: float) -> tuple[float, float]:
    """Full-image pixel -> thumbnail pixel (pixel centres map onto pixel centres)."""
    return ((uv[0] + 0.5) * scale - 0.5, (uv[1] + 0.5) * scale - 0.5)


def _shown(ctx: Context, keys: list[tuple[str, int]], lookup: Mapping[tuple[str, int], int]) -> list[tuple[str, int]]:
    known = [k for k in keys if k in lookup]
    rows = Frame(
        {
            "recording": objects([k[0] for k in known]),
            "frame_index": np.array([k[1] for k in known], dtype=np.int64),
            "status": objects([ctx.status[lookup[k]] for k in known]),
        },
        length=len(known),
    )
    shown = select_contact_sheet_frames(rows, per_status=CONTACT_SHEET_PER_STATUS)
    unknown = [k for k in keys if k not in lookup][:CONTACT_SHEET_PER_STATUS]
    return sorted(shown) + unknown


def _fk_pixels(ctx: Context, rows: list[tuple[str, int]], fk: list[np.ndarray | None]) -> dict[int, np.ndarray | None]:
    """FK positions of the given (recording, row)s projected into their recording's image ([1, 2] pixels per
    row, None where the camera entry is unusable), one projection per recording."""
    out: dict[int, np.ndarray | None] = {}
    if any(c is None for c in fk):
        return out
    by_recording: dict[str, list[int]] = {}
    for recording, row in rows:
        by_recording.setdefault(recording, []).append(row)
    for recording, mine in by_recording.items():
        camera = ctx.summary_recording(recording).camera
        if camera is None:
            continue
        xyz = np.column_stack([c[mine] for c in fk])  # type: ignore[index]
        pixels = world_to_pixels(camera, xyz)
        for k, row in enumerate(mine):
            out[row] = None if pixels is None else pixels[k : k + 1]
    return out


@dataclass(frozen=True)
class _DepthFacts:
    """What the depth_invalid decision used, per frame from samples and once from the run's depth params."""

    fraction: np.ndarray | None  # depth_valid_fraction (share of the decision square on the LED's surface)
    detail: np.ndarray | None  # status_detail
    paired: np.ndarray | None  # depth_stamp_ns is set
    half_px: int | None  # depth.window_px
    min_fraction: float | None  # depth.min_valid_fraction

    @staticmethod
    def of(ctx: Context) -> _DepthFacts:
        stamps = column(ctx.samples, "depth_stamp_ns")
        detail = np.asarray(ctx.samples["status_detail"], dtype=object) if "status_detail" in ctx.samples else None
        half = num(ctx.summary.param("depth", "window_px"))
        return _DepthFacts(
            fraction=column(ctx.samples, "depth_valid_fraction"),
            detail=detail,
            paired=None if stamps is None else np.isfinite(stamps),
            half_px=None if half is None else int(half),
            min_fraction=num(ctx.summary.param("depth", "min_valid_fraction")),
        )


def _depth_notes(row: int | None, depth: _DepthFacts, ev: FrameEvidence, uv: tuple[float, float] | None) -> list[str]:
    """The figures the depth_invalid decision used: its kind (status_detail), and for too few valid pixels the
    valid share of the (2 * depth.window_px + 1)^2 square against depth.min_valid_fraction, as the depth stage
    measured it (samples' depth_valid_fraction), not a count over the larger window shown."""
    if row is None:
        return []
    kind = depth.detail[row] if depth.detail is not None and isinstance(depth.detail[row], str) else None
    fraction = float(depth.fraction[row]) if depth.fraction is not None else math.nan
    paired = bool(depth.paired[row]) if depth.paired is not None else None
    if kind == "no_depth_frame" or (kind is None and paired is False):
        return ["depth: no depth frame paired with this color frame"]
    if kind == "no_depth_window" or (kind is None and not math.isfinite(fraction)):
        return ["depth: a depth frame is paired but no window around the LED was read"]
    out = [f"depth: {kind}"] if kind else []
    if math.isfinite(fraction):
        limit = f" < {depth.min_fraction:g} (depth.min_valid_fraction)" if depth.min_fraction is not None else ""
        if depth.half_px is not None:
            side = 2 * depth.half_px + 1
            out.append(
                f"{round(fraction * side * side)} of {side}×{side} px on the LED's surface: {fraction:.2f}{limit}"
            )
        else:
            out.append(f"depth_valid_fraction {fraction:.2f}{limit}")
    if ev.depth_window_m is not None and depth.half_px is not None and uv is not None:
        side = 2 * depth.half_px + 1
        shown = np.asarray(ev.depth_window_m).shape
        out.append(f"shown: {shown[1]}×{shown[0]} px around the LED, the {side}×{side} decided on outlined")
    return out


def _detail_notes(ctx: Context, recording: str, status: str, kind: Any) -> list[str]:
    """Which kind of its status a rejected frame is (status_detail), with the figure the decision used where
    the RMSE shown alone would not explain it: a frame off its neighbours is within the gate's RMSE."""
    if not isinstance(kind, str) or status == "accepted":
        return []
    if kind == "off_neighbours":
        applied = ctx.summary_recording(recording).calibration_applied
        limit = num(applied.neighbour_allow_rmse_m) if applied is not None else None
        where = f" by more than {limit * 1000.0:.2f} mm RMSE" if limit is not None else ""
        return [f"{status}: off_neighbours (the residual camera - FK is off its neighbours' median{where})"]
    if kind == "second_light":
        return [f"{status}: second_light (two lights where this arm's LED is expected, or a light but none there)"]
    return [f"{status}: {kind}"]


def _decision_square(
    uv: tuple[float, float] | None, origin: tuple[int, int], half_px: int | None, shape: tuple[int, ...]
) -> tuple[int, int, int, int] | None:
    """The decision's square in the shown window's pixels (pipeline.vision.depth: the LED's rounded pixel
    +- depth.window_px, the window's top-left pixel at ``origin``), clipped to the window; None when unknown."""
    if uv is None or half_px is None or not all(math.isfinite(c) for c in uv):
        return None
    cu, cv = round(uv[0]) - origin[0], round(uv[1]) - origin[1]
    c0, r0, c1, r1 = cu - half_px, cv - half_px, cu + half_px, cv + half_px
    height, width = shape[:2]
    if c1 < 0 or r1 < 0 or c0 >= width or r0 >= height:
        return None
    return max(c0, 0), max(r0, 0), min(c1, width - 1), min(r1, height - 1)


def contact_sheet(ctx: Context, evidence: Mapping[tuple[str, int], Any] | None) -> Any:
    if not evidence:
        return section("contact-sheet", [na("Image crops")])
    given = {(str(k[0]), int(k[1])): v for k, v in evidence.items()}
    lookup: dict[tuple[str, int], int] = {}
    if "frame_index" in ctx.samples.columns:
        frames = np.trunc(np.nan_to_num(numeric(ctx.samples["frame_index"]), nan=-1.0))
        # only the rows that can match a given key (a dict over every row costs ~6 us a row)
        candidates = np.flatnonzero(
            np.isin(ctx.rec, np.array(sorted({k[0] for k in given}), dtype=object))
            & np.isin(frames, np.array(sorted({float(k[1]) for k in given}), dtype=np.float64))
        )
        lookup = {(str(ctx.rec[i]), int(frames[i])): int(i) for i in candidates.tolist()}
    rmse = column(ctx.samples, "rmse")
    led_u, led_v = column(ctx.samples, "led_u"), column(ctx.samples, "led_v")
    fk = [column(ctx.samples, f"end_effector_{a}") for a in "xyz"]
    stamp = column(ctx.samples, "stamp_ns")
    stamp_values = ctx.samples["stamp_ns"] if stamp is not None else None  # exact (float64 rounds ns)
    depth = _DepthFacts.of(ctx)
    t = ctx.time_s()
    depth_lo = num(ctx.summary.param("depth", "min_m")) or 0.1
    depth_hi = num(ctx.summary.param("depth", "max_m")) or 3.0
    groups: dict[str, list[Tile]] = {}
    shown = _shown(ctx, sorted(given), lookup)
    projected = _fk_pixels(ctx, [(k[0], lookup[k]) for k in shown if k in lookup], fk)
    for key in shown:
        recording, frame = key
        row = lookup.get(key)
        status = str(ctx.status[row]) if row is not None else "not in samples"
        ev = evidence_of(given[key])
        images: list[Figure] = []
        notes: list[str] = []
        detected = row is not None and led_u is not None and led_v is not None and bool(np.isfinite(led_u[row]))
        uv = (float(led_u[row]), float(led_v[row])) if detected else None  # type: ignore[index]
        thumbnail = ev.thumbnail  # stored evidence decodes its JPEG on every read: once here
        if thumbnail is not None:
            prediction = None
            camera = ctx.summary_recording(recording).camera
            if row is not None and all(c is not None for c in fk):
                xyz = np.array([[c[row] for c in fk]])  # type: ignore[index]
                if not np.isfinite(xyz).all():
                    notes.append("FK: no joint state")
                elif camera is None:
                    notes.append("FK not projected: summary has no camera for this recording")
                else:
                    pixels = projected.get(row)
                    if pixels is None:
                        notes.append("FK not projected: camera entry unusable")
                    elif not np.isfinite(pixels).all():
                        notes.append("FK behind the camera")
                    else:
                        prediction = _to_thumbnail((float(pixels[0, 0]), float(pixels[0, 1])), ev.thumbnail_scale)
            det_thumb = _to_thumbnail(uv, ev.thumbnail_scale) if uv is not None else None
            png = thumbnail_png(thumbnail, det_thumb, prediction)
            images.append(figure_from_png(png, f"frame: {recording} frame {frame}", "frame", css="thumb"))
        else:
            notes.append("no full frame given")
        if not detected:
            notes.append("detection: none")
        images.append(
            figure_from_png(crop_png(ev.crop, mark_centre=detected), f"{recording} frame {frame}", "crop", css="crop")
        )
        if status == "depth_invalid":
            notes += _depth_notes(row, depth, ev, uv)
            window = None if ev.depth_window_m is None else np.asarray(ev.depth_window_m, dtype=float)
            if window is not None and window.ndim == 2 and window.size:
                valid = np.isfinite(window) & (window > 0)
                lo, hi = depth_lo, depth_hi
                if valid.any():  # colour over what the window holds, so near-equal depths stay apart
                    lo, hi = float(window[valid].min()) - 0.01, float(window[valid].max()) + 0.01
                square = _decision_square(uv, ev.window_origin, depth.half_px, window.shape)
                png = depth_window_png(window, lo, hi, square=square)
                images.append(figure_from_png(png, f"depth window: {recording} frame {frame}", "depth", css="depth"))
        elif row is not None:
            notes += _detail_notes(ctx, recording, status, depth.detail[row] if depth.detail is not None else None)
        lines = [f"{recording} · frame {frame}"]
        if row is not None and stamp is not None and stamp_values is not None and np.isfinite(stamp[row]):
            lines.append(f"t {t[row]:.2f} s · stamp {int(stamp_values[row])}")
        rmse_text = ""
        if row is not None and rmse is not None and np.isfinite(rmse[row]):
            rmse_text = f" · {rmse[row] * 1000.0:.1f} mm"
        lines.append(status + rmse_text)
        groups.setdefault(status, []).append(
            Tile(status, status_class(status), tuple(images), tuple(lines), tuple(notes))
        )
    order = [s for s in ctx.statuses if s in groups] + [s for s in groups if s not in ctx.statuses]
    blocks: list[Block] = [
        p(
            "The evidence behind each status, a deterministic sample per status: the frame (downscaled) with the "
            "detection as a cyan circle and the FK prediction projected through the camera as a magenta cross, "
            "the crop around the detection (image centre when none; cyan cross: the detected pixel), and for "
            "depth_invalid the depth window (viridis over the depths it holds; magenta checker: no depth)."
        )
    ]
    for status in order:
        total = int(np.count_nonzero(ctx.status == status)) if status in ctx.statuses else len(groups[status])
        shown = len(groups[status])
        blocks.append(h3(status, chip=status_class(status), note=f"{shown} shown of {total}"))
        blocks.append(Block("sheet", items=tuple(groups[status])))
    return section("contact-sheet", blocks)


# ----------------------------------------------------------------------------------------------------------
# sampling and cropping (used by the stage that has the images)


def select_contact_sheet_frames(
    samples: Any, per_status: int = CONTACT_SHEET_PER_STATUS, seed: int = 0
) -> list[tuple[str, int]]:
    """Which frames to crop: up to ``per_status`` frames of each status, in STATUSES order (by default as many
    as the sheet shows, so the stages that hand the report its evidence and the sheet agree).

    Deterministic for a given seed and independent of the row order of ``samples``. Within a status the pick is
    spread over recordings (round-robin over sorted recordings, a seeded shuffle within each), so one long
    recording does not fill the sheet.
    """
    if per_status < 0:
        raise DataError(f"per_status must be >= 0, got {per_status}")
    samples = as_frame(samples)
    if not len(samples) or not {"recording", "frame_index", "status"} <= set(samples.columns):
        return []
    n = len(samples)
    recording = text_column(samples, "recording", n, "nan")
    frame_index = np.asarray(np.ma.getdata(samples["frame_index"])).astype(np.int64)
    status = text_column(samples, "status", n, "nan")
    rec_codes, rec_names = factorize(recording, sort=True)
    order = np.lexsort((frame_index, rec_codes))  # by recording, then frame (stable)
    rec_codes, frame_index, status = rec_codes[order], frame_index[order], status[order]
    statuses = [*STATUSES, *sorted(set(status.tolist()) - set(STATUSES))]
    picked: list[tuple[str, int]] = []
    for index, name in enumerate(statuses):
        rng = np.random.default_rng([seed, index])
        mine = status == name
        codes, frames_of = rec_codes[mine], frame_index[mine]
        bounds = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1], True]) if codes.size else np.zeros(1, np.int64)
        queues = []
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            frames = frames_of[a:b]
            queues.append((str(rec_names[codes[a]]), frames[rng.permutation(frames.size)]))
        chosen: list[tuple[str, int]] = []
        depth = 0
        while len(chosen) < per_status and any(depth < q[1].size for q in queues):
            for rec, frames in queues:
                if depth < frames.size and len(chosen) < per_status:
                    chosen.append((rec, int(frames[depth])))
            depth += 1
        picked.extend(sorted(chosen))
    return picked


def crop_from_image(image: np.ndarray, led_u_px: float, led_v_px: float, size_px: int = 48) -> np.ndarray:
    """A ``size_px`` square crop whose centre pixel is the LED (or the image centre when u/v are NaN).

    Pixels outside the image are black, so the centre is always the detection; the report draws its cross there.
    """
    rgb = rgb_from_crop(image)
    height, width = rgb.shape[:2]
    if size_px < 1:
        raise DataError(f"crop size must be >= 1 px, got {size_px}")
    if math.isfinite(led_u_px) and math.isfinite(led_v_px):
        cu, cv = round(led_u_px), round(led_v_px)
    else:
        cu, cv = width // 2, height // 2
    half = size_px // 2
    out = np.zeros((size_px, size_px, 3), dtype=np.uint8)
    top, left = cv - half, cu - half
    src_top, src_left = max(top, 0), max(left, 0)
    src_bottom, src_right = min(top + size_px, height), min(left + size_px, width)
    if src_bottom > src_top and src_right > src_left:
        out[src_top - top : src_bottom - top, src_left - left : src_right - left] = rgb[
            src_top:src_bottom, src_left:src_right
        ]
    return out


__all__ = [
    "CONTACT_SHEET_PER_STATUS",
    "Tile",
    "contact_sheet",
    "crop_from_image",
    "evidence_of",
    "select_contact_sheet_frames",
    "world_to_pixels",
]
