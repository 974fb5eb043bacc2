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
