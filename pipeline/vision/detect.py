"""Find the tool-centre LED in a color frame, with sub-pixel accuracy.

The LED shows as a saturated near-white core inside a wide red halo, in a dark noisy room. Things that
look partly like it: dull red objects (red, but no bright core), small white glints (bright, but no red
halo) and noise. The old online node took the single brightest red pixel; here:

1. A cheap full-frame pass: every core pixel is bright and near-white, so min(R, G, B) is at least
   ``core_min_value * (1 - core_max_saturation / 255)``; one threshold pass finds those pixels (dull red
   objects never among them), which are grouped into 8 px cells. A few pixels on two rings around each
   cell are probed for red dominance ``R - max(G, B)``: cells with no red around them (glints, hot
   pixels) are dropped, the others are ranked reddest first (at most ``MAX_CANDIDATES``).
2. Each candidate gets a small-window analysis at full resolution: the near-white core (HSV value
   high, saturation low) nearest the candidate, then the red ring just outside that core.
3. Sub-pixel position: a Gaussian-windowed intensity centroid over the intensity above a local
   background model (a plane fitted to the window's border, plus a margin of its residual spread, so a
   table edge beside the LED does not pull it), iterated so the window follows the estimate.
4. Confidence: each piece of evidence is mapped to [0, 1] by a ramp that is exactly 0.5 at its
   threshold (``core_min_contrast``: the core's lowest channel above the local background's, which a
   reflection on a bright table lacks; ``core_min_value``, ``core_max_saturation``,
   ``halo_min_red_ratio``); the confidence is the weakest of them, so with ``min_confidence = 0.5`` a
   frame is ``found`` when every test passes.
5. Occlusion: the blob's point asymmetry about its centre; above ``occlusion_max_asymmetry`` a jaw
   covers part of the LED and the detection is flagged ``occluded`` (its position is biased, not fixed).
   The runner-up (another passing candidate) is reported too.

A white glint sitting on a dull red object has a core and a red ring, and passes these per-frame tests;
:func:`cross_frame_checks` rejects such a static false LED across frames (it stays put beside the moving
LED) and marks detections that jump off their neighbours' line.

Pixel convention: integer coordinates are pixel centres, ``u`` is the column and ``v`` the row, as in
OpenCV and CameraInfo K.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline.params import DetectParams

# Candidate cores examined per frame (reddest surroundings first); bright pixels are grouped into
# square cells of this side (px); rings (px) on which a candidate's surroundings are probed.
MAX_CANDIDATES = 6
# Where more cells qualify than MAX_CANDIDATES, at most this many of one region of touching cells come first
# (the rest after the other regions' cells), of a region larger than LED_REGION_CELLS cells (an LED's core
# spans at most 2x2 cells; two LEDs side by side can share a region, and both must stay candidates).
CELLS_PER_REGION = 2
LED_REGION_CELLS = 4
CANDIDATE_CELL_PX = 8
PROBE_RADII_PX = (3.0, 6.0)
# Candidates whose probe rings average less red dominance (R - max(G, B), 0-255) than this are not
# analysed: a glint's surroundings are the dark room (about 0); an LED halo's are 30 and more.
MIN_PROBE_REDNESS = 8.0
# Gaussian window of the sub-pixel centroid: sigma = this * core radius (px), at least 1 px.
CENTROID_SIGMA_SCALE = 1.0
CENTROID_ITERATIONS = 6
# A core whose radius exceeds that Gaussian's capped sigma and whose windowed centroid ends farther than this
# (px) from the core's own centre is a saturated plateau: the core's centre is taken.
PLATEAU_MAX_SHIFT_PX = 0.75
PLATEAU_DEPTH = 8  # (0-255) how far below the core's highest lowest channel the plateau reaches
# The halo ring: from (core radius + inner) to (core radius + outer) pixels from the centre.
HALO_RING_INNER_PX = 1.0
HALO_RING_OUTER_PX = 3.5
# Extra half-size (px) cut around a candidate to find its core: the halo peak can sit beside it.
CORE_SEARCH_MARGIN_PX = 4
# Against a background whose lowest channel leaves less than core_min_contrast of headroom to 255 (a lit
# wall, a white arm), a core must climb this share of that headroom instead: a saturated LED core climbs
# 0.85-1.0 of it (foreign scenes, tests/foreign_scenes.py), a dim reflection on a bright table about 0.7
# (tests/test_hard_scenes.py); never less than CONTRAST_FLOOR_SHARE of core_min_contrast.
CONTRAST_HEADROOM_SHARE = 0.8
CONTRAST_FLOOR_SHARE = 0.2
# A core still clipped by its search cut after re-centring is looked at in a cut this many times larger, to
# find how far it reaches: candidates on the same region are then one light (a long specular streak on a red
# cup gave two passing "LEDs", pushing the real LED out of the runner-up slot).
REGION_CUT_SCALE = 4
# Such a core is not an LED: its confidence is at most this (below any sensible min_confidence).
CLIPPED_CORE_CONFIDENCE = 0.1
# A later candidate this far (px) beyond an analysed core's halo ring is a peak of the same halo.
SAME_BLOB_MARGIN_PX = 4.0
# A runner-up closer than this (px) to the chosen detection is a second core of the same blob (a bloom
# or an occluder can split one), not a second light.
ALT_MIN_SEPARATION_PX = 8.0
# LedTracker's cheap pass over the frame outside its window looks at every this-many-th row only (an LED
# core is at least 2 px tall).
TRACK_GLOBAL_ROW_STEP = 2
# The FK hint's window is this many times track_window_px: the nominal arm's FK through the recording's camera
# pose misses the LED by up to ~50 px before calibration (median 25, at most 46 px on the bench session, whose
# arm and camera are off by 2-3 cm as a real lab's are).
HINT_WINDOW_SCALE = 2
# The bright-pixel pass thresholds at most this many bytes at a time (OpenCV runs a threshold of more than
# 1.5 times 64 kB on its thread pool); above it, the rows holding a bright byte are found first.
_THRESHOLD_MAX_BYTES = 1 << 16


@dataclass(frozen=True)
class LedDetection:
    """One frame's LED. ``u``, ``v`` (px, pixel-centre convention) are NaN when not found.

    ``peak_value``: brightest HSV value of the chosen core (0 when there was no candidate);
    ``halo_red_ratio``: mean R / max(mean G, mean B) of the ring around it; ``core_area_px``: pixels of
    the near-white core. They are reported for the best candidate even when it was rejected.
    """

    found: bool
    u: float
    v: float
    confidence: float
    peak_value: float
    halo_red_ratio: float
    core_area_px: int
    # Point asymmetry of the background-subtracted blob about (u, v), 0 (symmetric) to 1; above
    # ``occlusion_max_asymmetry`` the LED is partly covered (``occluded``) and (u, v) is biased away from
    # the cover: the frame stays found, flagged.
    asymmetry: float = 0.0
    occluded: bool = False
    # The runner-up: another candidate in the frame that passed every test (NaN: none). Cross-frame
    # checks fall back to it when the chosen one is a static false LED.
    alt_u: float = math.nan
    alt_v: float = math.nan
    alt_occluded: bool = False


NOT_FOUND = LedDetection(False, math.nan, math.nan, 0.0, 0.0, 1.0, 0)


def _ramp(x: float, threshold: float, full: float) -> float:
    """0.5 at ``threshold``, 1.0 at ``full``, linear between and beyond, clipped to [0, 1]."""
    return float(min(max(0.5 + 0.5 * (x - threshold) / (full - threshold), 0.0), 1.0))


def _probe_offsets() -> NDArray[np.int32]:
    """Pixel offsets (du, dv) [K, 2] on two rings (3 and 6 px) around a candidate core."""
    angles = np.arange(8) * (np.pi / 4.0)
    rings = [np.stack([np.cos(angles), np.sin(angles)], axis=1) * radius for radius in PROBE_RADII_PX]
    return np.rint(np.concatenate(rings)).astype(np.int32)


_PROBE_OFFSETS = _probe_offsets()


def _bright_bytes(
    rows: NDArray[np.uint8], floor: int, col0: int, row0: int, row_step: int, width: int
) -> NDArray[np.int64]:
    """Pixel indices (row * ``width`` + column) of the bytes >= ``floor`` in ``rows``, one per byte, in
    row-major order: ``rows`` is a view of a ``width``-pixel frame's HxW*3 bytes starting at byte column
    ``col0`` and row ``row0``, every ``row_step``-th row.

    Of many bytes, only the rows holding such a byte are thresholded, at most _THRESHOLD_MAX_BYTES at a
    time: a row maximum reads the bytes once and writes nothing (a dark frame has a few such rows), where
    the threshold of every row writes as many bytes again and findNonZero reads them back; and OpenCV runs
    a larger threshold on its thread pool, whose workers then spin (see :func:`_components`)."""
    if rows.size <= _THRESHOLD_MAX_BYTES:
        return _thresholded_bytes(rows, None, floor, col0, row0, row_step, width)
    lit = (np.maximum.reduce(rows, axis=1) >= floor).nonzero()[0]
    chunk = max(_THRESHOLD_MAX_BYTES // rows.shape[1], 1)
    parts = [
        _thresholded_bytes(rows[lit[i : i + chunk]], lit[i : i + chunk], floor, col0, row0, row_step, width)
        for i in range(0, len(lit), chunk)
    ]
    return np.concatenate(parts) if parts else np.empty(0, np.int64)


def _thresholded_bytes(
    rows: NDArray[np.uint8],
    row_index: NDArray[np.intp] | None,
    floor: int,
    col0: int,
    row0: int,
    row_step: int,
    width: int,
) -> NDArray[np.int64]:
    """:func:`_bright_bytes` of some of its rows (a copy), ``row_index`` their places in its (None: all)."""
    bright = cv2.findNonZero(cv2.threshold(rows, floor - 1, 255, cv2.THRESH_BINARY)[1])
    if bright is None:
        return np.empty(0, np.int64)
    bright = bright.reshape(-1, 2).astype(np.int64)
    # the byte's index row * 3 * width + byte column, // 3: the pixel's index row * width + column
    row = bright[:, 1] if row_index is None else row_index[bright[:, 1]]
    byte = row * (3 * width * row_step) + (bright[:, 0] + (3 * width * row0 + col0))
    byte //= 3
    return byte


def _full_pixels(parts: list[NDArray[np.int64]]) -> NDArray[np.int64]:
    """The pixel indices that occur three times (all three bytes bright) in ``parts``, once each, in the
    parts' order. Each part is row-major and no two share a row, so a pixel's bytes are consecutive and
    a pixel is full exactly where an index equals the one two places before it."""
    pixel = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return pixel[2:][pixel[2:] == pixel[:-2]]


def _core_floor(params: DetectParams) -> int:
    """The lowest channel every core pixel reaches: bright (value) and near-white (saturation)."""
    return max(math.ceil(params.core_min_value * (1.0 - params.core_max_saturation / 255.0)), 1)


def _candidates(rgb: NDArray[np.uint8], params: DetectParams) -> list[tuple[int, int]]:
    """Full-resolution (u, v) of possible LED cores, reddest surroundings first.

    Every core pixel has min(R, G, B) >= core_min_value * (1 - core_max_saturation / 255) (bright and
    near-white), so one threshold pass finds them all, dull red objects never among them. They are grouped
    into coarse cells; each cell is ranked by the red dominance of a few pixels on rings around it, and
    cells with no red around them at all (glints, hot pixels) are dropped.
    """
    height, width = rgb.shape[:2]
    flat = rgb.reshape(height, width * 3)
    return _ranked_cells(rgb, _full_pixels([_bright_bytes(flat, _core_floor(params), 0, 0, 1, width)]))


def _ranked_cells(rgb: NDArray[np.uint8], pixel: NDArray[np.int64]) -> list[tuple[int, int]]:
    """The cells (CANDIDATE_CELL_PX squares of the frame's grid) holding bright pixels (indices
    row * width + column), as their rounded mean point, reddest probe rings first (at most
    MAX_CANDIDATES, none below MIN_PROBE_REDNESS)."""
    if pixel.size == 0:
        return []
    height, width = rgb.shape[:2]
    v, u = np.divmod(pixel, width)
    cell = (v // CANDIDATE_CELL_PX) * (width // CANDIDATE_CELL_PX + 1) + u // CANDIDATE_CELL_PX
    counts = np.bincount(cell)
    occupied = (counts > 0).nonzero()[0]  # (nonzero of the int counts themselves is several times slower)
    # cell means of integer coordinates: exact sums, so the order of the pixels does not matter
    sums = np.array([np.bincount(cell, weights=u)[occupied], np.bincount(cell, weights=v)[occupied]])
    centres = np.rint(sums / counts[occupied]).astype(np.int32).T  # [cells, (u, v)]
    probe = centres[:, None, :] + _PROBE_OFFSETS  # [cells, K, (u, v)]
    np.maximum(probe, 0, out=probe)
    np.minimum(probe, (width - 1, height - 1), out=probe)
    colour = rgb[probe[..., 1], probe[..., 0]].astype(np.int16)  # [cells, K, 3]
    # mean red dominance on the rings (an integer sum over K, divided as np.mean divides it)
    redness = np.add.reduce(colour[..., 0] - np.maximum(colour[..., 1], colour[..., 2]), axis=1) / len(_PROBE_OFFSETS)
    order = (-redness).argsort(kind="stable")
    order = order[redness[order] >= MIN_PROBE_REDNESS]
    if len(order) > MAX_CANDIDATES:
        order = _spread_over_regions(order, occupied, width // CANDIDATE_CELL_PX + 1)
    ranked = centres.tolist()
    return [(ranked[i][0], ranked[i][1]) for i in order[:MAX_CANDIDATES].tolist()]


def _spread_over_regions(order: NDArray[np.intp], occupied: NDArray[np.intp], stride: int) -> NDArray[np.intp]:
    """``order`` (indices into ``occupied``, the cell numbers row * ``stride`` + column holding bright pixels)
    with at most CELLS_PER_REGION cells of each region of more than LED_REGION_CELLS touching cells first, in
    the same order, and the other cells of such regions after them: one large bright region (a specular streak
    along a red cup) must not fill every candidate slot and hide the LED."""
    rows, cols = np.divmod(occupied, stride)
    grid = np.zeros((int(rows.max()) + 1, stride), np.uint8)
    grid[rows, cols] = 1
    labels = cv2.connectedComponents(grid, connectivity=8)[1]
    size = np.bincount(labels[rows, cols])
    region = labels[rows[order], cols[order]]
    region[size[region] <= LED_REGION_CELLS] = -1 - np.arange(np.count_nonzero(size[region] <= LED_REGION_CELLS))
    rank_in_region = np.zeros(len(order), np.int64)
    seen: dict[int, int] = {}
    for k, label in enumerate(region.tolist()):
        rank_in_region[k] = seen.get(label, 0)
        seen[label] = rank_in_region[k] + 1
    first = rank_in_region < CELLS_PER_REGION
    return np.concatenate([order[first], order[~first]])  # the rest after, so no slot is left empty


def _track_window(width: int, height: int, u: float, v: float, half: int) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1) of the search window around (u, v), its edges on the candidate cell grid (so the
    cells inside hold exactly the pixels a full-frame pass gives them)."""
    cell = CANDIDATE_CELL_PX
    u0 = max((round(u) - half) // cell * cell, 0)
    v0 = max((round(v) - half) // cell * cell, 0)
    u1 = min(-(-(round(u) + half + 1) // cell) * cell, width)
    v1 = min(-(-(round(v) + half + 1) // cell) * cell, height)
    return u0, v0, u1, v1


def _tracked_candidates(
    rgb: NDArray[np.uint8], window: tuple[int, int, int, int], params: DetectParams
) -> list[tuple[int, int]]:
    """Candidates from every pixel of ``window`` and every TRACK_GLOBAL_ROW_STEP-th row outside it, ranked
    together as :func:`_candidates` ranks a full frame's: the window where the LED was gets the full
    search, the rest of the frame a cheap one, so the choice between candidates stays global.

    One threshold pass over every TRACK_GLOBAL_ROW_STEP-th row of the frame, plus one over each of the
    window's other rows, and the bytes grouped into pixels once."""
    floor = _core_floor(params)
    u0, v0, u1, v1 = window
    height, width = rgb.shape[:2]
    flat = rgb.reshape(height, width * 3)
    step = TRACK_GLOBAL_ROW_STEP
    parts = [_bright_bytes(flat[::step], floor, 0, 0, step, width)]
    for offset in range(1, step):
        first = v0 + (offset - v0) % step  # the window's rows with row % step == offset
        if first < v1:
            parts.append(_bright_bytes(flat[first:v1:step, 3 * u0 : 3 * u1], floor, 3 * u0, first, step, width))
    # (the order of the points does not matter: cell sums of integer coordinates are exact)
    return _ranked_cells(rgb, _full_pixels(parts))


def _cut(image: NDArray, u: int, v: int, half: int) -> tuple[NDArray, int, int]:
    """The window of half-size ``half`` around (u, v), clipped to the image, and its origin (u0, v0)."""
    height, width = image.shape[:2]
    u0, v0 = max(u - half, 0), max(v - half, 0)
    return image[v0 : min(v + half + 1, height), u0 : min(u + half + 1, width)], u0, v0


_CENTROID_GRID_CACHE: dict[tuple[int, int], NDArray[np.float64]] = {}


def _centroid_grid(height: int, width: int) -> NDArray[np.float64]:
    """The column indices then the row indices of a window shape, [W + H] float64, cached: both axes'
    Gaussian weights are computed in one pass over it."""
    key = (height, width)
    if key not in _CENTROID_GRID_CACHE:
        _CENTROID_GRID_CACHE[key] = np.concatenate(
            [np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)]
        )
    return _CENTROID_GRID_CACHE[key]


def _centroid(intensity: NDArray[np.float64], u: float, v: float, sigma: float) -> tuple[float, float]:
    """Iterated Gaussian-windowed centroid of a background-subtracted intensity window, from (u, v).

    The Gaussian is separable, so each iteration is three small matrix products. The column and row
    weights are computed together, elementwise as exp(scale * (index - centre) ** 2) each (the same
    values as computing them apart). Products are ``ndarray.dot``: the same BLAS calls as ``@``, with a
    fraction of its overhead on vectors this small.
    """
    height, width = intensity.shape
    grid = _centroid_grid(height, width)
    centre = np.empty(width + height)
    scale = -0.5 / (sigma * sigma)
    for _ in range(CENTROID_ITERATIONS):
        centre[:width], centre[width:] = u, v
        offset = grid - centre
        np.square(offset, out=offset)
        offset *= scale
        weight = np.exp(offset)  # [W + H]: the column weights, then the row weights
        moment = weight * grid
        weight_u, weight_v = weight[:width], weight[width:]
        along_u = weight_v.dot(intensity)  # [w]: the rows weighted and summed
        total = float(along_u.dot(weight_u))
        if total <= 0.0:
            break
        new_u = float(along_u.dot(moment[:width])) / total
        new_v = float(moment[width:].dot(intensity.dot(weight_u))) / total
        done = abs(new_u - u) < 1e-3 and abs(new_v - v) < 1e-3
        u, v = new_u, new_v
        if done:
            break
    return u, v


def _median(values: NDArray[np.uint8]) -> float:
    """``float(np.median(values.astype(np.float32)))`` of a small 1-D uint8 array, without np.median's
    overhead: the middle element, or the mean of the two middle ones (exact, in float32 as in float)."""
    ordered = sorted(values.tolist())
    half = len(ordered) // 2
    return float(ordered[half]) if len(ordered) % 2 else (ordered[half - 1] + ordered[half]) / 2.0


_FLOAT32 = struct.Struct("f")


def _float32(x: float) -> float:
    """``x`` rounded to the nearest float32. A float32 division of float32 operands is the float64
    division so rounded (float64 has more than twice float32's precision), with no numpy scalar."""
    return _FLOAT32.unpack(_FLOAT32.pack(x))[0]


def _mean_f32(values: NDArray[np.float32]) -> float:
    """``float(np.mean(values))`` of a non-empty 1-D float32 array, without np.mean's overhead: the same
    float32 sum, divided in float64 by the count and rounded to float32, as np.mean does."""
    return _float32(float(np.add.reduce(values)) / values.size)


@functools.cache
def _saturation_table() -> NDArray[np.float32]:
    """HSV saturation (value - lowest) * 255 / value of every (value, lowest) pair of uint8 channels, in
    float32 as on float32 channels (value 0: never a core pixel)."""
    value = np.arange(256, dtype=np.float32)[:, None]
    lowest = np.arange(256, dtype=np.float32)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (value - lowest) * 255.0 / value


_RIDGE = 1e-9 * np.eye(3)
_GRID_CACHE: dict[tuple[int, int, type], tuple[NDArray, NDArray]] = {}


def _grid(height: int, width: int, dtype: type = np.float32) -> tuple[NDArray, NDArray]:
    """(rows [H, 1], cols [1, W]) pixel indices of a window shape in ``dtype``, cached."""
    key = (height, width, dtype)
    if key not in _GRID_CACHE:
        _GRID_CACHE[key] = (np.arange(height, dtype=dtype)[:, None], np.arange(width, dtype=dtype)[None, :])
    return _GRID_CACHE[key]


def _border(image: NDArray) -> NDArray:
    """The outermost ring of pixels of a 2-D window, as one flat array."""
    return np.concatenate([image[0], image[-1], image[1:-1, 0], image[1:-1, -1]])


class _BorderModel(NamedTuple):
    """The plane a + b * col + c * row over a window shape's border pixels (in :func:`_border` order)."""

    index: NDArray[np.intp]  # [B]: the border pixels' flat indices in the window
    design: NDArray[np.float64]  # [B, 3]
    pinv: NDArray[np.float64]  # [3, B]: the design's pseudo-inverse
    basis: NDArray[np.float64]  # [3, H * W]: 1, col, row at every pixel


_BORDER_CACHE: dict[tuple[int, int], _BorderModel] = {}


def _border_model(height: int, width: int) -> _BorderModel:
    """The border model of a window shape, cached."""
    key = (height, width)
    if key not in _BORDER_CACHE:
        rows = np.arange(height, dtype=np.float64)
        cols = np.arange(width, dtype=np.float64)
        border_rows = np.concatenate([np.zeros(width), np.full(width, height - 1.0), rows[1:-1], rows[1:-1]])
        border_cols = np.concatenate([cols, cols, np.zeros(height - 2), np.full(height - 2, width - 1.0)])
        design = np.stack([np.ones_like(border_rows), border_cols, border_rows], axis=1)
        grid_r, grid_c = np.meshgrid(rows, cols, indexing="ij")
        basis = np.stack([np.ones_like(grid_r), grid_c, grid_r]).reshape(3, -1)
        index = _border(np.arange(height * width).reshape(height, width))
        _BORDER_CACHE[key] = _BorderModel(index, design, np.linalg.pinv(design), basis)
    return _BORDER_CACHE[key]


def _above_background(intensity: NDArray[np.float64]) -> NDArray[np.float64]:
    """The blob's intensity above a local background model, for the centroid (``intensity``: a
    C-contiguous window).

    The background is a plane fitted to the window's border (refitted without the worst quarter of the
    border, where the halo or a corner of a panel reaches it), so a brightness gradient or a table edge
    across the window is not a one-sided excess; a margin of twice the border's residual spread (a step
    edge's half height, or the noise) is removed too, so what is left of an edge does not pull the
    centroid towards the brighter side.
    """
    height, width = intensity.shape
    model = _border_model(height, width)
    design = model.design
    border = intensity.take(model.index)
    coef = model.pinv.dot(border)  # (ndarray.dot: the BLAS calls of @, with less overhead)
    residual = border - design.dot(coef)
    size = residual.size
    distance = np.abs(residual)
    cut = distance.copy()
    cut.partition((3 * size) // 4)
    keep = distance <= cut[(3 * size) // 4]
    if np.count_nonzero(keep) >= 4:
        kept = design[keep]
        # a (3, 3) system and a 1-D right-hand side: solved as one vector (numpy >= 2 treats only a 1-D b so)
        coef = np.linalg.solve(kept.T.dot(kept) + _RIDGE, kept.T.dot(border[keep]))
        residual = border - design.dot(coef)
    # medians, partitioning in place: only these order statistics of the residual are used from here
    residual.partition(size // 2)
    deviation = np.abs(residual - residual[size // 2])
    deviation.partition(size // 2)
    spread = 1.4826 * float(deviation[size // 2])
    above = intensity - coef.dot(model.basis).reshape(height, width)  # the plane: np.tensordot(coef, basis, 1)
    above -= 2.0 * spread
    return np.maximum(above, 0.0, out=above)


def _mirror_span(centre: float, size: int) -> tuple[int, int]:
    """The indices i in [0, size) whose mirror image ``2 * centre - i`` lies in [0, size - 1], as a range
    [first, stop): the same float test as on an index array, for each i (the mirror image falls as i grows,
    so they are one run; empty: first == stop)."""
    twice = 2.0 * centre
    if not math.isfinite(twice):
        return 0, 0
    # the bounds from the exact inequalities, then moved while the float test says otherwise
    first = min(max(math.ceil(twice - (size - 1)), 0), size)
    while first > 0 and twice - (first - 1) <= size - 1:
        first -= 1
    while first < size and not twice - first <= size - 1:
        first += 1
    stop = min(max(math.floor(twice) + 1, first), size)
    while stop < size and twice - stop >= 0:
        stop += 1
    while stop > first and not twice - (stop - 1) >= 0:
        stop -= 1
    return first, stop


def _asymmetry(signal: NDArray[np.float64], u: float, v: float, radius: float) -> float:
    """Point asymmetry of ``signal`` about (u, v) within ``radius``: sum |s - s_rot| / sum (s + s_rot).

    An LED, blurred along a straight path or not, saturated or not, is point-symmetric about its centre
    (~0.05 here); a jaw edge over part of it removes light on one side only (0.3 and more for a fifth of the
    light hidden). The 180-degree rotation about the sub-pixel centre is bilinear; pixels whose mirror image
    falls outside the window do not count: the disc test runs on the rows and columns whose mirror images
    are inside only (the pixels picked, in row-major order, are the same).
    """
    height, width = signal.shape
    rotation = np.array([[-1.0, 0.0, 2.0 * u], [0.0, -1.0, 2.0 * v]])
    rotated = cv2.warpAffine(signal.astype(np.float32), rotation, (width, height), flags=cv2.INTER_LINEAR)
    c0, c1 = _mirror_span(u, width)
    r0, r1 = _mirror_span(v, height)
    rows, cols = _grid(height, width, np.float64)
    disc = np.hypot(cols[:, c0:c1] - u, rows[r0:r1] - v) <= radius
    inside, mirrored = signal[r0:r1, c0:c1][disc], rotated[r0:r1, c0:c1][disc]
    total = float(np.add.reduce(inside + mirrored))
    if total <= 0.0:
        return 0.0
    return float(np.add.reduce(np.abs(inside - mirrored))) / total


@functools.lru_cache(maxsize=16)
def _core_lowest_table(core_min_value: float, core_max_saturation: float) -> NDArray[np.uint16]:
    """For each HSV value v (0-255): the least lowest channel l with which a pixel (v, l) is core, 256
    when none is. The core test ``v >= core_min_value and (v - l) * 255 <= core_max_saturation * v``
    (float32, as the window's channels are) is run on every (v, l) pair once; for a given v it holds from
    some l up ((v - l) * 255 is exact and falls as l grows), so ``l >= table[v]`` is the same test."""
    value = np.arange(256, dtype=np.float32)[:, None]
    lowest = np.arange(256, dtype=np.float32)[None, :]
    core = (value >= core_min_value) & ((value - lowest) * 255.0 <= core_max_saturation * value)
    first = np.where(core.any(axis=1), core.argmax(axis=1), 256).astype(np.uint16)
    assert np.array_equal(core, np.arange(256)[None, :] >= first[:, None]), "core test not monotonic in lowest"
    return first


class _Core(NamedTuple):
    """The core component picked in a cut around a candidate."""

    big: NDArray[np.uint8]  # the cut (a view of the frame) and its origin in the frame
    bu0: int
    bv0: int
    value: NDArray[np.uint8]  # the cut's HSV value (max channel) and lowest channel (min)
    lowest: NDArray[np.uint8]
    mask: NDArray[np.bool_]  # the component's pixels in the cut
    area: int
    u: float  # the component's centre in the cut
    v: float
    box: tuple[int, int, int, int]  # the component's pixels span [u0, u1) x [v0, v1) in the frame
    clipped: bool  # still clipped by the cut after re-centring: larger than an LED core can be


def _components(
    core: NDArray[np.bool_], origin: tuple[int, int], cu: int, cv: int
) -> tuple[NDArray[np.bool_], list[int], float, float]:
    """The 8-connected component of ``core`` (a cut at ``origin`` of the frame) whose centre is nearest the
    frame's pixel (cu, cv): its mask, [left, top, width, height, area] and centre in the cut, as
    cv2.connectedComponentsWithStats gives them.

    A core is mostly one component: a mask with a single contour (outer boundaries and holes are all
    listed) is one component without holes, whose statistics are the mask's own, computed without the
    labelling. That is cheaper, and the labelling is a parallel OpenCV call: where OpenCV has a thread
    pool (as many threads as cores by default), its workers spin for a while after each parallel call,
    so one call per frame keeps a second core busy."""
    mask = core.view(np.uint8)
    if len(cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)[0]) == 1:
        area = cv2.countNonZero(mask)
        sum_u, sum_v = cv2.findNonZero(mask).reshape(-1, 2).sum(axis=0).tolist()
        return core, [*cv2.boundingRect(mask), area], sum_u / area, sum_v / area  # the same division
    count, labels, stats, centres = cv2.connectedComponentsWithStats(mask, connectivity=8)
    label = 1
    if count > 2:
        distance = np.hypot(centres[1:, 0] + origin[0] - cu, centres[1:, 1] + origin[1] - cv)
        # A component that does not hold its own centre is a ring or a crescent: the red halo on a lit wall
        # passes the core test too (bright, and low saturation against the grey), beside the LED's core.
        # It is never chosen over a solid one.
        centre_px = np.rint(centres[1:]).astype(np.int64)
        height, width = labels.shape
        inside = (
            (centre_px[:, 0] >= 0) & (centre_px[:, 0] < width) & (centre_px[:, 1] >= 0) & (centre_px[:, 1] < height)
        )
        hollow = np.ones(count - 1, dtype=bool)
        hollow[inside] = labels[centre_px[inside, 1], centre_px[inside, 0]] != np.arange(1, count)[inside]
        if not hollow.all():
            distance[hollow] = np.inf
        label += int(np.argmin(distance))
    core_u, core_v = centres[label].tolist()
    return labels == label, stats[label].tolist(), core_u, core_v


def _find_core(rgb: NDArray[np.uint8], cu: int, cv: int, params: DetectParams) -> _Core | float:
    """The near-white core nearest the candidate, in one generous cut around it; when the core found there
    is clipped by the cut (the candidate sat off-centre), cut again on it. Without any core: the cut's
    peak value (max channel)."""
    core_lowest = _core_lowest_table(params.core_min_value, params.core_max_saturation)
    for _ in range(2):
        big, bu0, bv0 = _cut(rgb, cu, cv, params.window_px + CORE_SEARCH_MARGIN_PX)
        # channel max / min as two elementwise ops each (a reduction over a 3-long last axis is several
        # times slower on windows this small)
        red, green, blue = big[..., 0], big[..., 1], big[..., 2]
        value = np.maximum(red, green)
        np.maximum(value, blue, out=value)
        lowest = np.minimum(red, green)
        np.minimum(lowest, blue, out=lowest)
        core = lowest >= core_lowest.take(value)
        if not core.any():
            return float(value.max())
        # The core component nearest the candidate (a glint beside the LED is a separate component).
        mask, (left, top, box_w, box_h, area), core_u, core_v = _components(core, (bu0, bv0), cu, cv)
        clipped = (
            (left == 0 and bu0 > 0)
            or (top == 0 and bv0 > 0)
            or (left + box_w == big.shape[1] and bu0 + big.shape[1] < rgb.shape[1])
            or (top + box_h == big.shape[0] and bv0 + big.shape[0] < rgb.shape[0])
        )
        if not clipped:
            break
        cu, cv = round(core_u) + bu0, round(core_v) + bv0
    box = (bu0 + left, bv0 + top, bu0 + left + box_w, bv0 + top + box_h)
    if clipped:  # larger than the cut (a specular streak, a lit patch): how far it reaches, for _choose
        box = _region_box(rgb, core_lowest, round(core_u) + bu0, round(core_v) + bv0, box, params)
    return _Core(big, bu0, bv0, value, lowest, mask, area, core_u, core_v, box, clipped)


def _region_box(
    rgb: NDArray[np.uint8],
    core_lowest: NDArray[np.uint16],
    cu: int,
    cv: int,
    box: tuple[int, int, int, int],
    params: DetectParams,
) -> tuple[int, int, int, int]:
    """The bounding box (u0, v0, u1, v1) in the frame of the core region through (cu, cv) in a cut
    REGION_CUT_SCALE times the core search cut (``box``, the core's box in the search cut, where none)."""
    big, bu0, bv0 = _cut(rgb, cu, cv, REGION_CUT_SCALE * (params.window_px + CORE_SEARCH_MARGIN_PX))
    lowest = big.min(axis=2)
    core = (lowest >= core_lowest.take(big.max(axis=2))).view(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    label = int(labels[cv - bv0, cu - bu0])
    if count < 2 or label == 0:
        return box
    left, top, width, height = stats[label, :4].tolist()
    return (
        min(bu0 + left, box[0]),
        min(bv0 + top, box[1]),
        max(bu0 + left + width, box[2]),
        max(bv0 + top + height, box[3]),
    )


def _contrast_threshold(core_min_contrast: float, background: float) -> float:
    """The contrast a core needs above a local background (lowest channel, 0-255): ``core_min_contrast``,
    or CONTRAST_HEADROOM_SHARE of the headroom ``255 - background`` where that is less (not below
    CONTRAST_FLOOR_SHARE of ``core_min_contrast``)."""
    headroom = CONTRAST_HEADROOM_SHARE * (255.0 - background)
    if headroom >= core_min_contrast:
        return core_min_contrast
    return max(headroom, CONTRAST_FLOOR_SHARE * core_min_contrast)


def _halo_ratio(pixels: NDArray[np.uint8], ring: NDArray[np.bool_]) -> float:
    """Mean R / max(mean G, mean B, 1) over the ``ring`` pixels, each mean in float32 (1.0 for no ring):
    the channel sums are exact integers, and each division is float32's."""
    count = np.count_nonzero(ring)
    if not count:
        return 1.0
    red, green, blue = np.add.reduce(pixels[ring], axis=0).tolist()
    return _float32(_float32(red / count) / max(_float32(green / count), _float32(blue / count), 1.0))


def _evaluate(
    rgb: NDArray[np.uint8], cu: int, cv: int, params: DetectParams
) -> tuple[LedDetection, tuple[float, float, tuple[int, int, int, int]] | None]:
    """Analyse the window around one candidate: core, halo, sub-pixel centre, confidence.

    Also returns the core's centre and bounding box (u0, v0, u1, v1) in the frame (None without a core),
    so the caller can skip other candidates on the same blob.
    """
    found = _find_core(rgb, cu, cv, params)
    if isinstance(found, float):
        confidence = 0.5 * _ramp(found, params.core_min_value, 255.0)
        return LedDetection(False, math.nan, math.nan, confidence, found, 1.0, 0), None
    big, bu0, bv0, value, lowest, mask, area, core_u, core_v, box, clipped = found

    # The analysis window: half-size ``half`` around the core, inside ``big``.
    half = params.window_px
    ru, rv = round(core_u), round(core_v)
    su0, sv0 = max(ru - half, 0), max(rv - half, 0)
    su1, sv1 = min(ru + half + 1, big.shape[1]), min(rv + half + 1, big.shape[0])
    pixels, value, lowest = big[sv0:sv1, su0:su1], value[sv0:sv1, su0:su1], lowest[sv0:sv1, su0:su1]
    in_core = mask[sv0:sv1, su0:su1]
    core_in_frame = (core_u + bu0, core_v + bv0, box)
    core_u, core_v = core_u - su0, core_v - sv0  # in the analysis window

    core_value, core_lowest = value[in_core], lowest[in_core]
    peak = float(np.maximum.reduce(core_value))
    core_saturation = _mean_f32(_saturation_table()[core_value, core_lowest])
    core_radius = math.sqrt(area / math.pi)
    rows, cols = _grid(*pixels.shape[:2])
    radius = np.hypot(cols - core_u, rows - core_v)
    ring = (radius >= core_radius + HALO_RING_INNER_PX) & (radius <= core_radius + HALO_RING_OUTER_PX)
    halo_ratio = _halo_ratio(pixels, ring)

    # The core against the local background, on the lowest channel: a saturated white core stands far
    # above whatever surrounds it (dark room, bright table, red halo); a reflection on a bright table
    # or a grey highlight does not, at any exposure. Against a lit background (a wall, a white arm) no
    # core can stand core_min_contrast above it: there the core must climb CONTRAST_HEADROOM_SHARE of the
    # way from the background to the clip level instead (the same test in a dark room).
    background = _median(_border(lowest))
    contrast = float(np.maximum.reduce(core_lowest)) - background
    contrast_min = _contrast_threshold(params.core_min_contrast, background)
    contrast_full = contrast_min + max(0.5 * contrast_min, 1.0)
    confidence = min(
        _ramp(contrast, contrast_min, contrast_full),
        _ramp(peak, params.core_min_value, 255.0),
        _ramp(-core_saturation, -params.core_max_saturation, -0.25 * params.core_max_saturation),
        _ramp(
            math.log(halo_ratio),
            math.log(params.halo_min_red_ratio),
            math.log(2.0 * params.halo_min_red_ratio),
        ),
    )
    if clipped:
        # a near-white region larger than the search cut (a specular streak along a cup, a lamp): no LED
        # core is that large, and its centroid would depend on where the cut fell
        confidence = min(confidence, CLIPPED_CORE_CONFIDENCE)
    if confidence < params.min_confidence:
        return LedDetection(False, math.nan, math.nan, confidence, peak, halo_ratio, area), core_in_frame

    # the channel sum (exact integers), in float64 from the start
    intensity = np.add(pixels[..., 0], pixels[..., 1], dtype=np.float64)
    intensity += pixels[..., 2]
    intensity = _above_background(intensity)
    sigma = min(max(1.0, CENTROID_SIGMA_SCALE * core_radius), half / 3.0)
    sub_u, sub_v = _centroid(intensity, core_u, core_v, sigma)
    if (
        CENTROID_SIGMA_SCALE * core_radius > half / 3.0
        and math.hypot(sub_u - core_u, sub_v - core_v) > PLATEAU_MAX_SHIFT_PX
    ):
        # A saturated core wider than the window's Gaussian (a bloom, a motion-blurred streak) is a flat
        # plateau: the windowed centroid has nothing to climb and stops where it drifted (2-3 px off on a
        # 1280x720 streak, tests/foreign_scenes.py). The plateau's centre is taken: the core's pixels within
        # PLATEAU_DEPTH of its highest lowest channel (not the whole core: a white link behind the LED can
        # join it, at a lower level).
        top = in_core & (lowest >= int(np.maximum.reduce(core_lowest)) - PLATEAU_DEPTH)
        rows_top, cols_top = np.nonzero(top)
        sub_u, sub_v = float(cols_top.mean()), float(rows_top.mean())
    asymmetry = _asymmetry(intensity, sub_u, sub_v, core_radius + HALO_RING_OUTER_PX)
    detection = LedDetection(
        found=True,
        u=sub_u + su0 + bu0,
        v=sub_v + sv0 + bv0,
        confidence=confidence,
        peak_value=peak,
        halo_red_ratio=halo_ratio,
        core_area_px=area,
        asymmetry=asymmetry,
        occluded=asymmetry > params.occlusion_max_asymmetry,
    )
    return detection, core_in_frame


def detect_led(rgb: NDArray[np.uint8], params: DetectParams) -> LedDetection:
    """The LED in one HxWx3 uint8 RGB frame (BGR frames must be converted first), a full-frame search.

    A HxW mono8 frame has no colour, so no red halo: it returns not found.
    """
    if _is_mono(rgb):
        return NOT_FOUND
    return _choose(rgb, _candidates(rgb, params), params)


def _is_mono(rgb: NDArray[np.uint8]) -> bool:
    if rgb.ndim == 2:
        return True
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an HxWx3 uint8 array, got shape {rgb.shape} dtype {rgb.dtype}")
    return False


def _choose(rgb: NDArray[np.uint8], candidates: list[tuple[int, int]], params: DetectParams) -> LedDetection:
    """Analyse candidates in order (skipping other peaks of a halo already analysed) until two passed:
    the more confident is the detection, the other its runner-up; the most confident rejected one when
    none passed."""
    best = NOT_FOUND  # the most confident rejected candidate, while none passed
    passed: list[LedDetection] = []
    seen: list[tuple[float, float, float]] = []  # (u, v, reach) of cores already analysed
    boxes: list[tuple[int, int, int, int]] = []  # and their bounding boxes
    for cu, cv in candidates:
        if any((cu - u) ** 2 + (cv - v) ** 2 <= reach * reach for u, v, reach in seen):
            continue  # another peak of a halo already analysed
        result, core = _evaluate(rgb, cu, cv, params)
        if core is not None:
            core_u, core_v, box = core
            reach = math.sqrt(result.core_area_px / math.pi) + HALO_RING_OUTER_PX + SAME_BLOB_MARGIN_PX
            seen.append((core_u, core_v, reach))
            if any(_overlapping(box, other) for other in boxes):
                # the same bright region as a core already analysed, reached from farther along it: a
                # streak longer than the analysis cut (a specular line on a cup) is one light, not two
                boxes.append(box)
                continue
            boxes.append(box)
        if result.found and not (
            passed and math.hypot(result.u - passed[0].u, result.v - passed[0].v) < ALT_MIN_SEPARATION_PX
        ):
            passed.append(result)
            if len(passed) == 2:
                break  # the chosen one and a runner-up: all that is reported
        elif result.confidence > best.confidence or best is NOT_FOUND:
            best = result
    if not passed:
        return best
    passed.sort(key=lambda d: -d.confidence)  # stable: the reddest candidate first among equals
    if len(passed) == 1:
        return passed[0]
    return dataclasses.replace(passed[0], alt_u=passed[1].u, alt_v=passed[1].v, alt_occluded=passed[1].occluded)


def _overlapping(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    """Whether two pixel boxes [u0, u1) x [v0, v1) share a pixel."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


class LedTracker:
    """:func:`detect_led` over the frames of one stream, in order, searching where the LED was first.

    With a previous detection (found in the frame before), the frame's bright pixels are looked for at
    full resolution in a window of half-size ``track_window_px`` around it (edges on the candidate cell
    grid) and on every TRACK_GLOBAL_ROW_STEP-th row outside it, so that a second light elsewhere (a
    static false LED, the LED after a jump) is still weighed against it and reported as the runner-up.
    The candidates of both are ranked and analysed at full resolution exactly as a full-frame search's
    are, so the choice stays global. When that finds nothing that passes, or the LED was not found in the
    frame before, a window around ``hint`` (where forward kinematics puts the LED, once the camera pose is
    known: :class:`pipeline.vision.projection.LedProjection`) is searched the same way. A full-frame
    :func:`detect_led` runs instead when neither window gives a detection (the first frame without a hint,
    the LED hidden, a small LED the sparse rows missed), and on every ``full_search_every``-th frame of a
    track.

    The result of a frame depends on the frames before it: call :meth:`detect` once per frame, in the
    stream's order, from one thread at a time (ingest runs it on one thread while frames are decoded on
    others), so that one recording always gives the same detections. ``full_searches`` and
    ``tracked`` count the frames of each kind, ``hinted`` the tracked ones found by the hint's search (in
    its window, or on the rows outside it).
    """

    def __init__(self, params: DetectParams) -> None:
        self.params = params
        self._last: tuple[float, float] | None = None
        self._since_full = 0
        self.full_searches = 0
        self.tracked = 0
        self.hinted = 0

    def detect(
        self, rgb: NDArray[np.uint8], hint: Callable[[], tuple[float, float] | None] | None = None
    ) -> LedDetection:
        """The frame's detection; ``hint`` (called only when needed) gives the LED's expected (u, v) or None."""
        params = self.params
        if _is_mono(rgb):
            self._last = None
            return NOT_FOUND
        if params.track_window_px > 0 and self._since_full < params.full_search_every - 1:
            height, width = rgb.shape[:2]
            searched = None
            if self._last is not None:
                searched = _track_window(width, height, *self._last, params.track_window_px)
                det = _choose(rgb, _tracked_candidates(rgb, searched, params), params)
                if det.found:
                    return self._tracked(det)
            expected = hint() if hint is not None else None
            if expected is not None:
                window = _track_window(width, height, *expected, HINT_WINDOW_SCALE * params.track_window_px)
                if window != searched:
                    det = _choose(rgb, _tracked_candidates(rgb, window, params), params)
                    if det.found:
                        self.hinted += 1
                        return self._tracked(det)
        det = _choose(rgb, _candidates(rgb, params), params)
        self._since_full = 0
        self.full_searches += 1
        self._last = (det.u, det.v) if det.found else None
        return det

    def _tracked(self, det: LedDetection) -> LedDetection:
        self._since_full += 1
        self.tracked += 1
        self._last = (det.u, det.v)
        return det


# Cross-frame checks. A "site" is a place (within STATIC_SITE_PX) where detections recur in at least
# STATIC_MIN_FRAMES frames; neighbours of a frame for the jump check lie within JUMP_MAX_DT_S of it.
STATIC_SITE_PX = 1.5
STATIC_MIN_FRAMES = 3
JUMP_MAX_DT_S = 0.1


@dataclass(frozen=True)
class CrossFrameResult:
    """Per-frame outcome of :func:`cross_frame_checks` (arrays [N] in the order given).

    ``found``, ``u``, ``v``, ``occluded``: the detections after the checks (a static false LED replaced by
    the frame's runner-up when that one is not static too, else not found); ``static_false``: the detector's choice was
    a static false LED; ``jump``: found, but far from where its neighbours in time put the LED.
    """

    found: NDArray[np.bool_]
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    occluded: NDArray[np.bool_]
    static_false: NDArray[np.bool_]
    jump: NDArray[np.bool_]


PAIRS_PER_BLOCK = 1 << 20  # candidate pairs compared at once by _points_within


def _points_within(points: NDArray[np.float64], radius: float) -> NDArray[np.int64]:
    """For each point [P, 2], how many points (itself included) lie within ``radius``.

    Points are binned on a grid of ``radius`` cells, so each is compared only with the points of the 3x3
    cells around its own (any point within ``radius`` is in one of them): the same counts as comparing
    every pair (the same squared-distance test, term for term), in about P x (points near it) instead of
    P^2 steps (a 120 s recording's 3600 detections: 0.44 s before). At most PAIRS_PER_BLOCK pairs are
    held at once."""
    n = len(points)
    counts = np.zeros(n, dtype=np.int64)
    if n == 0:
        return counts
    cell = np.floor(points / radius).astype(np.int64)
    cell -= cell.min(axis=0) - 1  # every cell index >= 1, so a neighbour's index is >= 0
    rows = int(cell[:, 1].max()) + 2
    key = cell[:, 0] * rows + cell[:, 1]
    order = np.argsort(key, kind="stable")
    sorted_key, sorted_points = key[order], points[order]
    limit = radius * radius
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            target = key + (du * rows + dv)
            lo = np.searchsorted(sorted_key, target, side="left")
            lengths = np.searchsorted(sorted_key, target, side="right") - lo
            ends = np.cumsum(lengths)
            start = 0
            while start < n:
                # the points [start, stop) and their candidates, at most PAIRS_PER_BLOCK pairs (one point's
                # candidates always fit in, however many there are)
                base = int(ends[start - 1]) if start else 0
                stop = max(int(np.searchsorted(ends, base + PAIRS_PER_BLOCK, side="right")), start + 1)
                span = lengths[start:stop]
                owner = np.repeat(np.arange(start, stop), span)
                offsets = np.arange(owner.size) - np.repeat(ends[start:stop] - span - base, span)
                other = sorted_points[np.repeat(lo[start:stop], span) + offsets]
                d2 = ((points[owner] - other) ** 2).sum(axis=1)
                counts += np.bincount(owner[d2 <= limit], minlength=n)
                start = stop
    return counts


def _static_sites(points: NDArray[np.float64], radius: float, min_frames: int) -> list[NDArray[np.float64]]:
    """Centres of places where at least ``min_frames`` points gather within ``radius`` (greedy, densest first)."""
    sites: list[NDArray[np.float64]] = []
    if len(points) < min_frames:
        return sites
    counts = _points_within(points, radius)
    free = counts >= min_frames
    while free.any():
        seed = int(np.flatnonzero(free)[np.argmax(counts[free])])
        near = np.hypot(*(points - points[seed]).T) <= radius
        centre = np.median(points[near & free], axis=0)
        members = np.hypot(*(points - centre).T) <= radius
        if members.sum() >= min_frames:
            sites.append(centre)
        free &= ~(near | members)
    return sites


def cross_frame_checks(
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    found: NDArray[np.bool_],
    stamps_ns: NDArray[np.int64],
    params: DetectParams,
    alt_u: NDArray[np.float64] | None = None,
    alt_v: NDArray[np.float64] | None = None,
    occluded: NDArray[np.bool_] | None = None,
    alt_occluded: NDArray[np.bool_] | None = None,
) -> CrossFrameResult:
    """Checks across a recording's frames that one frame alone cannot make.

    Static false LED: a white glint on a dull red object passes every per-frame test, but it stays put
    while the LED moves. A site where detections (chosen or runner-up) recur in at least
    ``STATIC_MIN_FRAMES`` frames is false when, in the frames where it is seen, the *other* detection of the
    same frame travels more than ``params.static_min_travel_px``: two things seen at once, one moving with
    the arm, one still. A real LED's dwell is never seen together with a moving second LED, so it stays.
    Limits: a false LED seen only while the real one is hidden, or only during one dwell, cannot be told
    from the LED.

    Jump: a found frame whose position is farther than ``params.jump_px`` from the straight line between its
    found neighbours in time (within ``JUMP_MAX_DT_S`` either side), and farther than they are from theirs,
    is marked (one neighbour only: farther than twice ``jump_px`` from it); on a smooth move the LED is
    within a fraction of a pixel of that line.
    """
    n = len(found)
    u = np.asarray(u, dtype=np.float64).copy()
    v = np.asarray(v, dtype=np.float64).copy()
    found = np.asarray(found, dtype=bool).copy()
    occluded = np.zeros(n, dtype=bool) if occluded is None else np.asarray(occluded, dtype=bool).copy()
    a_occluded = np.zeros(n, dtype=bool) if alt_occluded is None else np.asarray(alt_occluded, dtype=bool)
    a_u = np.full(n, np.nan) if alt_u is None else np.asarray(alt_u, dtype=np.float64)
    a_v = np.full(n, np.nan) if alt_v is None else np.asarray(alt_v, dtype=np.float64)
    has_alt = found & np.isfinite(a_u) & np.isfinite(a_v)
    static_false = np.zeros(n, dtype=bool)
    chosen = np.stack([u, v], axis=1)
    runner = np.stack([a_u, a_v], axis=1)
    points = np.concatenate([chosen[found], runner[has_alt]])
    for centre in _static_sites(points, STATIC_SITE_PX, STATIC_MIN_FRAMES):
        at_chosen = found & (np.hypot(*(chosen - centre).T) <= STATIC_SITE_PX)
        at_alt = has_alt & (np.hypot(*(np.nan_to_num(runner, nan=1e9) - centre).T) <= STATIC_SITE_PX)
        partner = np.where(at_chosen[:, None], runner, chosen)[(at_chosen & has_alt) | at_alt]
        partner = partner[np.hypot(*(partner - centre).T) > ALT_MIN_SEPARATION_PX]
        if len(partner) >= 2 and np.ptp(partner, axis=0).max() >= params.static_min_travel_px:
            static_false |= at_chosen
    swap = static_false & has_alt
    if swap.any():
        still = np.zeros(n, dtype=bool)  # a runner-up sitting on a false site too is no better
        for i in np.flatnonzero(swap):
            still[i] = np.any(static_false & (np.hypot(u - a_u[i], v - a_v[i]) <= STATIC_SITE_PX))
        take = swap & ~still
        u[take], v[take], occluded[take] = a_u[take], a_v[take], a_occluded[take]
        found[static_false & ~take] = False
    else:
        found[static_false] = False
    u[~found], v[~found] = np.nan, np.nan
    occluded &= found
    return CrossFrameResult(found, u, v, occluded, static_false, _jumps(u, v, found, stamps_ns, params.jump_px))


def _jumps(
    u: NDArray[np.float64], v: NDArray[np.float64], found: NDArray[np.bool_], stamps_ns: NDArray[np.int64], limit: float
) -> NDArray[np.bool_]:
    """Found frames far from the line between their found neighbours in time (see cross_frame_checks)."""
    jump = np.zeros(len(found), dtype=bool)
    idx = np.flatnonzero(found)
    if idx.size < 2:
        return jump
    idx = idx[np.argsort(np.asarray(stamps_ns)[idx], kind="stable")]
    t = (np.asarray(stamps_ns, dtype=np.int64)[idx] - int(np.asarray(stamps_ns)[idx[0]])) * 1e-9
    p = np.stack([u[idx], v[idx]], axis=1)
    prev_ok = np.concatenate([[False], np.diff(t) <= JUMP_MAX_DT_S])
    next_ok = np.concatenate([np.diff(t) <= JUMP_MAX_DT_S, [False]])
    prev_p, next_p = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
    prev_t, next_t = np.roll(t, 1), np.roll(t, -1)
    span = np.where(prev_ok & next_ok, next_t - prev_t, 1.0)
    w = np.where(prev_ok & next_ok, (t - prev_t) / np.maximum(span, 1e-12), 0.0)
    line = prev_p + (next_p - prev_p) * w[:, None]
    both = prev_ok & next_ok
    residual = np.where(both, np.hypot(*(p - line).T), 0.0)
    # An outlier also pushes its neighbours' lines off by half as much: only the peak residual is the jump.
    peak = (residual >= np.roll(residual, 1) * np.where(prev_ok, 1.0, 0.0)) & (
        residual >= np.roll(residual, -1) * np.where(next_ok, 1.0, 0.0)
    )
    off_line = (residual > limit) & peak
    lone_prev = prev_ok & ~next_ok & (np.hypot(*(p - prev_p).T) > 2 * limit)
    lone_next = next_ok & ~prev_ok & (np.hypot(*(p - next_p).T) > 2 * limit)
    jump[idx] = (both & off_line) | lone_prev | lone_next
    return jump
