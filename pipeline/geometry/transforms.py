"""Rigid transforms, Euler angles and pinhole camera geometry.

Conventions: a transform named ``a2b`` maps points expressed in frame ``a`` into frame ``b``
(``p_b = a2b @ p_a``), so ``b2c @ a2b == a2c``. Roll, pitch, yaw are fixed-axis X, Y, Z angles:
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ROS / URDF rpy). Lengths are metres, angles radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Rotation from a ROS optical frame (z forward, x right, y down) into its camera_link
# (x forward, y left, z up): REP 103's standard "optical" rotation, rpy = (-pi/2, 0, -pi/2).
OPTICAL2LINK_ROTATION: FloatArray = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=np.float64)

# |cos(pitch)| below this counts as the pitch = +-pi/2 branch of the Euler extraction.
EULER_TOLERANCE = 1e-9


def matrix_from_rpy(rpy: ArrayLike) -> FloatArray:
    """Rotation matrices [..., 3, 3] from roll, pitch, yaw [..., 3] (R = Rz Ry Rx)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    if rpy.shape[-1] != 3:
        raise ValueError(f"rpy must have shape [..., 3], got {rpy.shape}")
    cr, cp, cy = np.cos(rpy[..., 0]), np.cos(rpy[..., 1]), np.cos(rpy[..., 2])
    sr, sp, sy = np.sin(rpy[..., 0]), np.sin(rpy[..., 1]), np.sin(rpy[..., 2])
    out = np.empty((*rpy.shape[:-1], 3, 3), dtype=np.float64)
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def rpy_from_matrix(rotation: ArrayLike, tolerance: float = EULER_TOLERANCE) -> FloatArray:
    """Roll, pitch, yaw [..., 3] from rotation matrices [..., 3, 3] (or 4x4 transforms).

    Vectorised form of the seed collector's extraction, including its gimbal branch: when
    ``|R00|`` and ``|R10|`` are both within ``tolerance`` of zero, pitch is +-pi/2, yaw is 0 and
    roll comes from the first two rows.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] not in ((3, 3), (4, 4)):
        raise ValueError(f"rotation must have shape [..., 3, 3] or [..., 4, 4], got {r.shape}")
    r00, r10, r20 = r[..., 0, 0], r[..., 1, 0], r[..., 2, 0]
    r01, r11, r21, r22 = r[..., 0, 1], r[..., 1, 1], r[..., 2, 1], r[..., 2, 2]
    regular = (np.abs(r00) > tolerance) | (np.abs(r10) > tolerance)

    pitch = np.arctan2(-r20, np.hypot(r00, r10))
    cos_p = np.where(regular, np.cos(pitch), 1.0)
    yaw = np.where(regular, np.arctan2(r10 / cos_p, r00 / cos_p), 0.0)
    roll = np.where(regular, np.arctan2(r21 / cos_p, r22 / cos_p), 0.0)

    # Gimbal branch (pitch = +-pi/2), exactly as the seed writes it.
    gimbal_pitch = np.where(r20 > 0, -np.pi / 2, np.pi / 2)
    with np.errstate(invalid="ignore"):
        roll_from_r11 = -np.arctan2(r01, r11)
        roll_from_asin = np.where(gimbal_pitch > 0, np.arcsin(np.clip(r01, -1, 1)), -np.arcsin(np.clip(r01, -1, 1)))
    gimbal_roll = np.where(np.abs(r11) > tolerance, roll_from_r11, roll_from_asin)

    pitch = np.where(regular, pitch, gimbal_pitch)
    roll = np.where(regular, roll, gimbal_roll)
    return np.stack([roll, pitch, yaw], axis=-1)


def transform_from_xyz_rpy(xyz: ArrayLike, rpy: ArrayLike) -> FloatArray:
    """A 4x4 homogeneous transform from a translation (m) and roll, pitch, yaw (rad)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.shape != (3,):
        raise ValueError(f"xyz must have shape [3], got {xyz.shape}")
    out = np.eye(4)
    out[:3, :3] = matrix_from_rpy(rpy)
    out[:3, 3] = xyz
    return out


def matrix_from_quaternion(quat_xyzw: ArrayLike) -> FloatArray:
    """The rotation matrix of a quaternion in ROS order (x, y, z, w), normalised first (as scipy's
    ``Rotation.from_quat``, which the tests compare against). Written out because importing
    ``scipy.spatial.transform`` costs 0.7-1.8 s of every run's start-up for this one formula (measured with
    ``python -X importtime``); raises ValueError for a zero or non-finite quaternion."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have shape [4], got {q.shape}")
    norm = float(np.sqrt(q @ q))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"quaternion {q.tolist()} has no rotation (zero or non-finite norm)")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_from_quaternion(xyz: ArrayLike, quat_xyzw: ArrayLike) -> FloatArray:
    """A 4x4 transform from a translation and a unit quaternion in ROS order (x, y, z, w)."""
    out = np.eye(4)
    out[:3, :3] = matrix_from_quaternion(quat_xyzw)
    out[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return out


def invert_transform(a2b: ArrayLike) -> FloatArray:
    """The inverse of rigid transforms [..., 4, 4] (``b2a`` from ``a2b``)."""
    a2b = np.asarray(a2b, dtype=np.float64)
    rot_t = np.swapaxes(a2b[..., :3, :3], -1, -2)
    out = np.zeros_like(a2b)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, a2b[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def placement(reference2world: ArrayLike, own2world: ArrayLike, atol: float = 1e-6) -> FloatArray | None:
    """``own``'s frame in ``reference``'s (``reference^-1 own``): where one recording's /tf_static puts its
    camera against another's; None when the two poses are the same to ``atol`` (metres and rotation entries: a
    micrometre, what a float32 round trip of a /tf_static leaves)."""
    ref = np.asarray(reference2world, dtype=np.float64)
    own = np.asarray(own2world, dtype=np.float64)
    if np.allclose(ref, own, rtol=0.0, atol=atol):
        return None
    return invert_transform(ref) @ own


def apply_transform(a2b: ArrayLike, points_a: ArrayLike) -> FloatArray:
    """Map points [..., 3] in frame a into frame b with one 4x4 transform ``a2b``."""
    a2b = np.asarray(a2b, dtype=np.float64)
    points_a = np.asarray(points_a, dtype=np.float64)
    return points_a @ a2b[:3, :3].T + a2b[:3, 3]


def optical2link_transform() -> FloatArray:
    """4x4 transform from a camera's optical frame to its camera_link (no translation)."""
    out = np.eye(4)
    out[:3, :3] = OPTICAL2LINK_ROTATION
    return out


def skew(v: FloatArray) -> FloatArray:
    """Skew matrices [..., 3, 3] of vectors [..., 3] (skew(v) @ w == v x w)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out
