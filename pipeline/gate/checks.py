"""The gate: FK of the synced joints versus the camera-derived LED position, one status per frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.geometry.transforms import FloatArray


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
) -> NDArray[np.object_]:
    """Exactly one status per frame, by the CONTRACT's precedence (first failing check wins)."""
    n = len(led_found)
    status = np.full(n, "accepted", dtype=object)
    # apply in reverse precedence so that earlier (stronger) reasons overwrite later ones
    checks = [
        ("rmse_above_gate", ~(np.asarray(rmse) <= allow_rmse_m)),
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
) -> NDArray[np.object_]:
    """Which kind of its status each frame is (None where accepted); the kinds are schemas/samples.yaml's
    ``status_details``.

    ``led_detected``: the detector found an LED in the frame before the checks across frames (a static false
    LED found but dropped is ``static_false_led``); ``depth_paired``: a depth frame is paired;
    ``depth_valid_fraction``: NaN where no depth window was read; ``joint_gap_s``: NaN where there is no joint
    sample on one side.
    """
    status = np.asarray(status, dtype=object)
    detail = np.full(len(status), None, dtype=object)
    kinds = {
        "led_not_found": [("not_detected", ~np.asarray(led_detected, dtype=bool)), ("static_false_led", None)],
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
