"""Depth at the LED and deprojection into the camera's optical frame.

Two steps, so a caller can keep a small window per frame instead of the frame (ingest does):

1. ``depth_window(depth_raw, u, v, half)`` cuts a copy of the pixels around the LED while the frame is
   in memory; its top-left pixel is ``window_origin(u, v, half)``.
2. Later, ``depth_from_window(window, metres_per_unit, u - u0, v - v0, params)`` gives the robust depth.
   ``depth_at_pixel`` does both on a whole frame.

The depth statistic: the valid pixels (finite, > 0, within ``[min_m, max_m]``) of the
(2 * window_px + 1)^2 square around the pixel are split into surfaces at depth gaps; the LED's
surface is the one under the LED pixel (or, where that pixel has no depth, the nearest surface with
enough support), so a window that straddles the gripper's silhouette does not mix in the wall behind.
The depth is that surface's robust plane (least squares, outliers rejected; the median where a plane
is not determined) evaluated at the sub-pixel LED position, so a tilted surface is not read half a
pixel off; ``valid_fraction`` is the surface's share of the square. Below ``min_valid_fraction`` the
depth is NaN (the frame is ``depth_invalid``).

``optical_from_pixels`` deprojects pixels at depths (z along the optical axis, as aligned RealSense
depth is) into points in the optical frame (x right, y down, z forward), undoing the camera_info
distortion: plumb_bob / rational_polynomial with ``cv2.undistortPoints``, equidistant with
``cv2.fisheye.undistortPoints``, iterated to convergence.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import DataError
from pipeline.geometry.transforms import FloatArray
from pipeline.params import DepthParams
from pipeline.records import CameraModel

# Neighbouring sorted depths farther apart than max(EDGE_GAP_M, EDGE_GAP_FRACTION * depth) belong to
# different surfaces (the gripper and the wall behind it, or a flying pixel at the silhouette).
EDGE_GAP_M = 0.015
EDGE_GAP_FRACTION = 0.03
# A surface needs at least this share of the valid pixels to be chosen when the LED pixel has no depth.
MIN_SURFACE_SHARE = 0.2
# A plane is fitted to the surface (to follow its tilt to the sub-pixel LED position) from this many
# pixels on; residuals within this (or 3 robust sigmas) count as inliers.
MIN_PLANE_PIXELS = 8
PLANE_MIN_TOLERANCE_M = 0.0015

# Distortion models by camera_info name.
PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")
FISHEYE_MODELS = ("equidistant", "fisheye")
# Undistortion iterations: count and pixel-error epsilon (OpenCV's default is 5 fixed iterations).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def window_origin(u: float, v: float, half: int) -> tuple[int, int]:
    """Top-left pixel (u0, v0) of :func:`depth_window`'s window: ``max(round(u) - half, 0)``, same for v."""
    return max(round(u) - half, 0), max(round(v) - half, 0)


def depth_window(depth_raw: NDArray, u: float, v: float, half: int) -> NDArray:
    """A copy of the pixels within ``half`` of the pixel nearest (u, v), clipped to the frame.

    The window's top-left pixel is :func:`window_origin`; it is smaller than (2 * half + 1)^2 where the
    frame's border clips it, and empty (0 x 0) when (u, v) is not finite or not on the frame.
    Raw units and dtype are kept (uint16 mm or float32 m).
    """
    height, width = depth_raw.shape[:2]
    if not (math.isfinite(u) and math.isfinite(v)) or not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
        return np.zeros((0, 0), dtype=depth_raw.dtype)
    cu, cv = round(u), round(v)
    u0, v0 = window_origin(u, v, half)
    return depth_raw[v0 : min(cv + half + 1, height), u0 : min(cu + half + 1, width)].copy()


def _surface_members(values_m: NDArray[np.float64], centre_m: float) -> NDArray[np.intp]:
    """Indices into ``values_m`` of the LED's surface: the gap-separated depth group holding
    ``centre_m`` (the LED pixel's own depth; NaN when it has none), else the nearest group with enough
    support."""
    order = np.argsort(values_m, kind="stable")
    ordered = values_m[order]
    gaps = np.maximum(EDGE_GAP_M, EDGE_GAP_FRACTION * ordered[:-1])
    breaks = np.flatnonzero(np.diff(ordered) > gaps) + 1
    if breaks.size == 0:
        return order
    groups = np.split(order, breaks)  # nearest surface first
    support = MIN_SURFACE_SHARE * ordered.size
    if math.isfinite(centre_m):
        group = groups[int(np.searchsorted(breaks, np.searchsorted(ordered, centre_m), side="right"))]
        if group.size >= support:
            return group
    for group in groups:
        if group.size >= support:
            return group
    return max(groups, key=len)


def _surface_depth_at(z_m: NDArray[np.float64], du: NDArray[np.float64], dv: NDArray[np.float64]) -> float:
    """Depth of one surface at offset (0, 0) from its pixels' depths ``z_m`` at offsets (du, dv) px.

    A least-squares plane (one round of outlier rejection) follows a tilted surface to the LED's
    sub-pixel position; the median is the fallback where a plane is not determined, and the plane
    may not stray from the median by more than the noise allows.
    """
    median = float(np.median(z_m))
    if z_m.size < MIN_PLANE_PIXELS:
        return median
    design = np.stack([np.ones_like(du), du, dv], axis=1)
    keep = np.ones(z_m.size, dtype=bool)
    for _ in range(2):
        if keep.sum() < MIN_PLANE_PIXELS or np.linalg.matrix_rank(design[keep]) < 3:
            return median
        coef = np.linalg.lstsq(design[keep], z_m[keep], rcond=None)[0]
        residual = z_m - design @ coef
        spread = 1.4826 * float(np.median(np.abs(residual[keep])))
        keep = np.abs(residual) <= max(3.0 * spread, PLANE_MIN_TOLERANCE_M)
    spread_z = 1.4826 * float(np.median(np.abs(z_m - median)))
    if abs(coef[0] - median) > max(3.0 * spread_z, PLANE_MIN_TOLERANCE_M):
        return median
    return float(coef[0])


def depth_from_window(
    window: NDArray, metres_per_unit: float, u: float, v: float, params: DepthParams
) -> tuple[float, float]:
    """Robust depth (m) at (u, v) given in the window's own pixel coordinates, and its valid fraction.

    ``window`` is raw depth (uint16 with ``metres_per_unit`` 0.001, or float metres with 1.0; 0 and
    NaN are invalid), e.g. from :func:`depth_window`, with ``u - u0, v - v0``. Pixels of the square
    outside the window (the frame's border) count as invalid. ``valid_fraction`` is the share of the
    (2 * window_px + 1)^2 square on the LED's surface. Returns ``(nan, fraction)`` when that is below
    ``min_valid_fraction``, ``(nan, 0.0)`` when (u, v) is not on the window.
    """
    height, width = window.shape[:2]
    if not (math.isfinite(u) and math.isfinite(v)) or not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
        return math.nan, 0.0
    cu, cv, half = round(u), round(v), params.window_px
    su0, sv0 = max(cu - half, 0), max(cv - half, 0)
    square = window[sv0 : cv + half + 1, su0 : cu + half + 1]
    metres = square.astype(np.float64) * metres_per_unit
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(metres) & (metres >= params.min_m) & (metres <= params.max_m) & (metres > 0)
    rows, cols = np.nonzero(valid)
    if rows.size == 0:
        return math.nan, 0.0
    values = metres[rows, cols]
    centre = float(metres[cv - sv0, cu - su0]) if valid[cv - sv0, cu - su0] else math.nan
    members = _surface_members(values, centre)
    fraction = members.size / float(params.side_px * params.side_px)
    if fraction < params.min_valid_fraction:
        return math.nan, fraction
    du = cols[members] + su0 - u
    dv = rows[members] + sv0 - v
    return _surface_depth_at(values[members], du.astype(np.float64), dv.astype(np.float64)), fraction


def depths_from_windows(
    windows: NDArray, metres_per_unit: float, u: ArrayLike, v: ArrayLike, params: DepthParams
) -> tuple[FloatArray, FloatArray]:
    """:func:`depth_from_window` for N windows of one shape [N, H, W] at once: depths and valid fractions [N].

    The same surfaces, the same plane fits and the same fallbacks, computed for every frame together (a
    per-frame loop costs about 0.3 ms a frame, more than detecting the LED). Results equal the one-window
    function's up to the rounding of the least-squares solver (~1e-16 m).
    """
    windows = np.asarray(windows)
    n, height, width = windows.shape
    u = np.asarray(u, dtype=np.float64).reshape(n)
    v = np.asarray(v, dtype=np.float64).reshape(n)
    depth = np.full(n, np.nan)
    fraction = np.zeros(n)
    with np.errstate(invalid="ignore"):
        on = np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    if not on.any():
        return depth, fraction
    idx = np.flatnonzero(on)
    half, side = params.window_px, params.side_px
    # The square around the rounded pixel, in window coordinates; pixels off the window are invalid.
    offsets = np.arange(-half, half + 1)
    cols = np.rint(u[idx])[:, None, None].astype(np.int64) + offsets[None, None, :]
    rows = np.rint(v[idx])[:, None, None].astype(np.int64) + offsets[None, :, None]
    cols, rows = np.broadcast_to(cols, (idx.size, side, side)), np.broadcast_to(rows, (idx.size, side, side))
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    picked = windows[idx[:, None, None], np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)]
    metres = picked.astype(np.float64) * metres_per_unit
    with np.errstate(invalid="ignore"):
        valid = inside & np.isfinite(metres) & (metres >= params.min_m) & (metres <= params.max_m) & (metres > 0)
    flat_valid = valid.reshape(idx.size, -1)
    values = np.where(flat_valid, metres.reshape(idx.size, -1), np.inf)
    du = cols.reshape(idx.size, -1) - u[idx, None]
    dv = rows.reshape(idx.size, -1) - v[idx, None]
    members = _surface_member_masks(values, flat_valid, half * side + half)
    count = members.sum(axis=1)
    frac = count / float(side * side)
    fraction[idx] = np.where(flat_valid.any(axis=1), frac, 0.0)
    fitted = flat_valid.any(axis=1) & (frac >= params.min_valid_fraction)
    if fitted.any():
        f = np.flatnonzero(fitted)
        depth[idx[f]] = _surface_depths_at(values[f], members[f], du[f], dv[f])
    return depth, fraction


def _masked_median(values: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Row-wise median of ``values`` where ``mask`` (rows with no element give NaN), as np.median does."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    count = mask.sum(axis=1)
    lo = np.take_along_axis(ordered, np.maximum((count - 1) // 2, 0)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(ordered, np.maximum(count // 2, 0)[:, None], axis=1)[:, 0]
    return np.where(count > 0, (lo + hi) / 2.0, np.nan)


def _surface_member_masks(values: NDArray[np.float64], valid: NDArray[np.bool_], centre: int) -> NDArray[np.bool_]:
    """Row-wise :func:`_surface_members` as masks over the square's pixels (invalid values are +inf)."""
    n, size = values.shape
    order = np.argsort(values, axis=1, kind="stable")
    ordered = np.take_along_axis(values, order, axis=1)
    n_valid = valid.sum(axis=1)
    position = np.arange(size)[None, :]
    in_range = position < n_valid[:, None]
    with np.errstate(invalid="ignore"):
        gaps = np.maximum(EDGE_GAP_M, EDGE_GAP_FRACTION * ordered[:, :-1])
        breaks = (np.diff(ordered, axis=1) > gaps) & in_range[:, 1:]
    label = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(breaks, axis=1)], axis=1)
    one_hot = (label[:, :, None] == np.arange(size)[None, None, :]) & in_range[:, :, None]
    sizes = one_hot.sum(axis=1)  # [n, group]
    support = MIN_SURFACE_SHARE * n_valid
    enough = sizes >= support[:, None]
    chosen = np.where(enough.any(axis=1), np.argmax(enough, axis=1), np.argmax(sizes, axis=1))
    centre_value = values[:, centre]
    has_centre = valid[:, centre]
    centre_pos = np.minimum((ordered < centre_value[:, None]).sum(axis=1), size - 1)
    centre_group = label[np.arange(n), centre_pos]
    centre_ok = has_centre & (sizes[np.arange(n), centre_group] >= support)
    chosen = np.where(centre_ok, centre_group, chosen)
    in_sorted = in_range & (label == chosen[:, None])
    members = np.zeros_like(in_sorted)
    np.put_along_axis(members, order, in_sorted, axis=1)
    return members


def _plane_fits(
    design: NDArray[np.float64], z: NDArray[np.float64], keep: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Least-squares planes on the kept pixels of each row, and whether each was determined (rank 3 on
    at least MIN_PLANE_PIXELS pixels, with numpy's matrix_rank tolerance)."""
    masked = design * keep[:, :, None]
    singular = np.linalg.svd(masked, compute_uv=False)
    kept = keep.sum(axis=1)
    tol = singular.max(axis=1) * np.maximum(kept, 3) * np.finfo(np.float64).eps
    determined = (kept >= MIN_PLANE_PIXELS) & ((singular > tol[:, None]).sum(axis=1) == 3)
    coef = np.zeros((z.shape[0], 3))
    if determined.any():
        d = np.flatnonzero(determined)
        target = np.where(keep[d], z[d], 0.0)
        coef[d] = (np.linalg.pinv(masked[d]) @ target[:, :, None])[:, :, 0]
    return coef, determined


def _surface_depths_at(
    values: NDArray[np.float64], members: NDArray[np.bool_], du: NDArray[np.float64], dv: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Row-wise :func:`_surface_depth_at` over each row's member pixels."""
    median = _masked_median(values, members)
    design = np.stack([np.ones_like(du), du, dv], axis=2)
    z = np.where(members, values, 0.0)
    coef, determined = _plane_fits(design, z, members)
    residual = np.abs(z - np.einsum("nkj,nj->nk", design, coef))
    spread = 1.4826 * _masked_median(residual, members)
    keep = members & (residual <= np.maximum(3.0 * spread, PLANE_MIN_TOLERANCE_M)[:, None])
    coef, determined_again = _plane_fits(design, z, keep)
    spread_z = 1.4826 * _masked_median(np.abs(z - median[:, None]), members)
    plane_ok = determined & determined_again
    plane_ok &= np.abs(coef[:, 0] - median) <= np.maximum(3.0 * spread_z, PLANE_MIN_TOLERANCE_M)
    return np.where(plane_ok, coef[:, 0], median)


def depth_at_pixel(
    depth_raw: NDArray, metres_per_unit: float, u: float, v: float, params: DepthParams
) -> tuple[float, float]:
    """Robust depth (m) at pixel (u, v) of a whole depth frame, and its valid fraction.

    Same as cutting :func:`depth_window` and calling :func:`depth_from_window`; NaN off the frame.
    """
    window = depth_window(depth_raw, u, v, params.window_px)
    if window.size == 0:
        return math.nan, 0.0
    u0, v0 = window_origin(u, v, params.window_px)
    return depth_from_window(window, metres_per_unit, u - u0, v - v0, params)


def distortion_problem(camera: CameraModel) -> str | None:
    """Why ``camera``'s distortion cannot be undone (an unknown model, a wrong number of coefficients, values
    that are not numbers); None when :func:`normalized_from_pixels` can use it."""
    D = np.asarray(camera.D, dtype=np.float64).ravel()
    if not np.all(np.isfinite(D)):
        return "CameraInfo D holds values that are not finite numbers"
    if not np.any(D != 0.0):
        return None
    model = (camera.distortion_model or "").lower()
    if model in PINHOLE_MODELS:
        if D.size not in (4, 5, 8, 12, 14):
            return f"{model} distortion needs 4, 5, 8, 12 or 14 coefficients, got {D.size}"
        return None
    if model in FISHEYE_MODELS:
        if D.size < 4 or np.any(D[4:] != 0.0):
            return f"{model} distortion needs 4 coefficients, got {D.size}"
        return None
    return (
        f"distortion model {camera.distortion_model!r} is not supported (plumb_bob, rational_polynomial, equidistant)"
    )


def normalized_from_pixels(u: ArrayLike, v: ArrayLike, camera: CameraModel) -> FloatArray:
    """Undistorted normalised image coordinates [N, 2] (x / z, y / z) of pixels (u, v) [N]."""
    uv = np.stack([np.asarray(u, dtype=np.float64).ravel(), np.asarray(v, dtype=np.float64).ravel()], axis=1)
    out = np.full(uv.shape, np.nan)
    finite = np.all(np.isfinite(uv), axis=1)
    if not finite.any():
        return out
    K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
    D = np.asarray(camera.D, dtype=np.float64).ravel()
    points = uv[finite].reshape(-1, 1, 2)
    model = (camera.distortion_model or "").lower()
    problem = distortion_problem(camera)
    if problem is not None:
        raise DataError(f"camera_info: {problem}")
    if not np.any(D != 0.0):
        y = (points[:, 0, 1] - K[1, 2]) / K[1, 1]
        x = (points[:, 0, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        out[finite] = np.stack([x, y], axis=1)
    elif model in PINHOLE_MODELS:
        out[finite] = cv2.undistortPoints(points, K, D, criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
    else:  # FISHEYE_MODELS: distortion_problem refused every other model
        undistorted = cv2.fisheye.undistortPoints(points, K, D[:4].reshape(4, 1), criteria=UNDISTORT_CRITERIA)
        out[finite] = undistorted.reshape(-1, 2)
    return out


def pixels_from_optical(points: ArrayLike, camera: CameraModel) -> FloatArray:
    """Pixels [N, 2] (u, v) of optical-frame points [N, 3] through the camera's intrinsics and distortion (the
    inverse of :func:`optical_from_pixels`); NaN for a point with a NaN or at most 1 cm in front of the camera."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full((len(pts), 2), np.nan)
    ok = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0.01)
    if not ok.any():
        return out
    K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
    D = np.asarray(camera.D, dtype=np.float64).ravel()
    model = (camera.distortion_model or "").lower()
    zero = np.zeros(3)
    if not np.any(D != 0.0):
        x, y = pts[ok, 0] / pts[ok, 2], pts[ok, 1] / pts[ok, 2]
        out[ok] = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1)
    elif model in PINHOLE_MODELS:
        out[ok] = cv2.projectPoints(pts[ok].reshape(-1, 1, 3), zero, zero, K, D)[0].reshape(-1, 2)
    elif model in FISHEYE_MODELS:
        out[ok] = cv2.fisheye.projectPoints(pts[ok].reshape(-1, 1, 3), zero, zero, K, D[:4])[0].reshape(-1, 2)
    else:
        raise DataError(
            f"camera_info: distortion model {camera.distortion_model!r} is not supported "
            f"(plumb_bob, rational_polynomial, equidistant)"
        )
    return out


def optical_from_pixels(u: ArrayLike, v: ArrayLike, depth_m: ArrayLike, camera: CameraModel) -> FloatArray:
    """Points [N, 3] (m) in the optical frame of pixels (u, v) [N] at depths ``depth_m`` [N] (along z).

    A point with any NaN input is NaN throughout.
    """
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    z = np.asarray(depth_m, dtype=np.float64).ravel()
    if not (u.shape == v.shape == z.shape):
        raise ValueError(f"u, v and depth_m must have the same length, got {u.shape}, {v.shape}, {z.shape}")
    xy = normalized_from_pixels(u, v, camera)
    points = np.stack([xy[:, 0] * z, xy[:, 1] * z, z], axis=1)
    points[~np.all(np.isfinite(points), axis=1)] = np.nan
    return points
