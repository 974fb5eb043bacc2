"""The gate: FK of the synced joints versus the camera-derived LED position, one status per frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.geometry.transforms import FloatArray
from pipeline.params import RESIDUAL_GATE_FLOOR_M


def rmse_m(fk_xyz: FloatArray, camera_xyz: FloatArray) -> FloatArray:
    """sqrt((dx^2 + dy^2 + dz^2) / 3) per row (the seed's RMSE); NaN where either side is NaN."""
    d = np.asarray(fk_xyz, dtype=np.float64) - np.asarray(camera_xyz, dtype=np.float64)
    return np.sqrt(np.sum(d * d, axis=-1) / 3.0)


def assign_status(
    led_found: NDArray[np.bool_],
    depth_valid: NDArray[np.bool_],
    joints_ok: NDArray[np.bool_],
    camera_x_m: FloatArray,
    rmse: FloatArray,
    *,
    x_range_m: float,
    allow_rmse_m: float,
    off_neighbours: NDArray[np.bool_] | None = None,
) -> NDArray[np.object_]:
    """Exactly one status per frame, by the CONTRACT's precedence (first failing check wins).
    ``off_neighbours``: frames the neighbour check failed (:func:`neighbour_rmse`), also ``rmse_above_gate``."""
    n = len(led_found)
    status = np.full(n, "accepted", dtype=object)
    above = ~(np.asarray(rmse) <= allow_rmse_m)
    if off_neighbours is not None:
        above = above | np.asarray(off_neighbours, dtype=bool)
    # apply in reverse precedence so that earlier (stronger) reasons overwrite later ones
    checks = [
        ("rmse_above_gate", above),
        ("x_out_of_range", np.asarray(camera_x_m) > x_range_m),
        ("no_joint_state", ~np.asarray(joints_ok, dtype=bool)),
        ("depth_invalid", ~np.asarray(depth_valid, dtype=bool)),
        ("led_not_found", ~np.asarray(led_found, dtype=bool)),
    ]
    for name, failed in checks:
        status[failed] = name
    return status


def status_detail(
    status: NDArray[np.object_],
    *,
    led_detected: NDArray[np.bool_],
    depth_paired: NDArray[np.bool_],
    depth_valid_fraction: FloatArray,
    joint_gap_s: FloatArray,
    rmse: FloatArray,
    off_neighbours: NDArray[np.bool_] | None = None,
    second_light: NDArray[np.bool_] | None = None,
) -> NDArray[np.object_]:
    """Which kind of its status each frame is (None where accepted); the kinds are schemas/samples.yaml's
    ``status_details``.

    ``led_detected``: the detector found an LED in the frame before the checks across frames (a static false
    LED found but dropped is ``static_false_led``); ``depth_paired``: a depth frame is paired;
    ``depth_valid_fraction``: NaN where no depth window was read; ``joint_gap_s``: NaN where there is no joint
    sample on one side; ``off_neighbours``: frames within the gate that the neighbour check failed;
    ``second_light``: frames whose light the other-arm check dropped (two lights there, or none there).
    """
    status = np.asarray(status, dtype=object)
    detail = np.full(len(status), None, dtype=object)
    kinds = {
        "led_not_found": [
            ("not_detected", ~np.asarray(led_detected, dtype=bool)),
            ("second_light", np.zeros(len(status), bool) if second_light is None else second_light),
            ("static_false_led", None),
        ],
        "depth_invalid": [
            ("no_depth_frame", ~np.asarray(depth_paired, dtype=bool)),
            ("no_depth_window", np.isnan(np.asarray(depth_valid_fraction, dtype=np.float64))),
            ("too_few_valid_pixels", None),
        ],
        "no_joint_state": [
            ("outside_joint_samples", np.isnan(np.asarray(joint_gap_s, dtype=np.float64))),
            ("joint_gap", None),
        ],
        "x_out_of_range": [("x_above_range", None)],
        "rmse_above_gate": [
            ("no_camera_position", np.isnan(np.asarray(rmse, dtype=np.float64))),
            ("off_neighbours", np.zeros(len(status), bool) if off_neighbours is None else off_neighbours),
            ("above_allow_rmse", None),
        ],
    }
    for name, options in kinds.items():
        left = status == name
        for kind, where in options:  # the first kind that holds; the last one takes the rest
            pick = left if where is None else left & where
            detail[pick] = kind
            left = left & ~pick
    return detail


# The neighbour check (calibrated arm): what the calibrated DH cannot model (servos sitting off their readings by
# a different amount at each dwell, gravity sag, lag) leaves a residual camera - FK of millimetres that changes
# smoothly in time, so the global gate widens with it; a wrong detection is a jump off that smooth residual.
NEIGHBOUR_FRAMES = 4  # frames with a camera position and joints each side whose residuals are the reference
NEIGHBOUR_WINDOW_S = 0.5  # neighbours farther in time do not count (a gap)
NEIGHBOUR_MIN = 2  # fewer neighbours: the frame is not checked
NEIGHBOUR_SIGMAS = 5.0  # threshold = max(NEIGHBOUR_SIGMAS x the recording's robust sigma, NEIGHBOUR_FLOOR_M)
NEIGHBOUR_FLOOR_M = RESIDUAL_GATE_FLOOR_M  # the automatic gate's floor: a detection 5 mm off (RMSE 2.89 mm) is caught
# median of sqrt(chi2_3 / 3) for unit per-axis noise: turns the median deviation RMSE into a per-axis sigma
_MEDIAN_RMSE_PER_SIGMA = 0.8881


def neighbour_rmse(residual_m: FloatArray, stamps_ns: NDArray[np.int64]) -> FloatArray:
    """Per frame, the RMSE (the gate's sqrt(|d|^2 / 3)) of ``residual_m`` [N, 3] (camera - FK, frames in time
    order) off the median residual of its :data:`NEIGHBOUR_FRAMES` neighbours with a residual on each side,
    within :data:`NEIGHBOUR_WINDOW_S`; NaN where the frame has no residual or fewer than :data:`NEIGHBOUR_MIN`
    neighbours. The median of neighbours placed symmetrically follows a residual that changes linearly, and one
    wrong neighbour does not move it."""
    residual = np.asarray(residual_m, dtype=np.float64)
    out = np.full(len(residual), np.nan)
    idx = np.flatnonzero(np.isfinite(residual).all(axis=1))
    m = len(idx)
    if m <= NEIGHBOUR_MIN:
        return out
    steps = np.concatenate([np.arange(-NEIGHBOUR_FRAMES, 0), np.arange(1, NEIGHBOUR_FRAMES + 1)])
    pos = np.arange(m)[:, None] + steps[None, :]  # [m, 2K] positions among the frames with a residual
    inside = (pos >= 0) & (pos < m)
    neighbour = idx[np.clip(pos, 0, m - 1)]
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    window_ns = np.int64(round(NEIGHBOUR_WINDOW_S * 1e9))
    near = inside & (np.abs(stamps[neighbour] - stamps[idx][:, None]) <= window_ns)
    checked = near.sum(axis=1) >= NEIGHBOUR_MIN
    values = np.where(near[checked][..., None], residual[neighbour[checked]], np.nan)
    reference = np.nanmedian(values, axis=1)
    deviation = residual[idx[checked]] - reference
    out[idx[checked]] = np.sqrt(np.sum(deviation * deviation, axis=1) / 3.0)
    return out


def neighbour_allow_rmse_m(neighbour_rmse_m: FloatArray, ceiling_m: float) -> float:
    """The recording's neighbour threshold: max(:data:`NEIGHBOUR_SIGMAS` x the robust per-axis sigma of its
    frames' :func:`neighbour_rmse`, :data:`NEIGHBOUR_FLOOR_M`), at most ``ceiling_m`` (the gate itself)."""
    values = np.asarray(neighbour_rmse_m, dtype=np.float64)
    values = values[np.isfinite(values)]
    sigma = float(np.median(values)) / _MEDIAN_RMSE_PER_SIGMA if len(values) else 0.0
    return min(max(NEIGHBOUR_SIGMAS * sigma, NEIGHBOUR_FLOOR_M), float(ceiling_m))
