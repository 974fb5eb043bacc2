"""Forward kinematics (modified DH), vectorised over frames.

Link i from link i-1 is ``RotX(alpha) TransX(a) RotZ(q_i + offset) TransZ(d)``;
the end-effector (LED) pose in the world is ``base2world @ links @ tool2flange``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipeline.geometry.robot import N_JOINTS, Robot
from pipeline.geometry.transforms import FloatArray, rpy_from_matrix


def link_transforms(dh: FloatArray, q: FloatArray) -> FloatArray:
    """Per-link transforms [N, 6, 4, 4] for joint angles q [N, 6] and a DH table [6, 4] (a, alpha, d, offset)."""
    a, alpha, d, offset = dh[:, 0], dh[:, 1], dh[:, 2], dh[:, 3]
    theta = q + offset
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    n = q.shape[0]
    t = np.zeros((n, q.shape[1], 4, 4), dtype=np.float64)
    t[..., 0, 0] = ct
    t[..., 0, 1] = -st
    t[..., 0, 3] = a
    t[..., 1, 0] = st * ca
    t[..., 1, 1] = ct * ca
    t[..., 1, 2] = -sa
    t[..., 1, 3] = -sa * d
    t[..., 2, 0] = st * sa
    t[..., 2, 1] = ct * sa
    t[..., 2, 2] = ca
    t[..., 2, 3] = ca * d
    t[..., 3, 3] = 1.0
    return t


def tool2world(robot: Robot, joints_rad: ArrayLike) -> FloatArray:
    """End-effector (LED) transforms [N, 4, 4] in the world for joints [N, 6] in chain order."""
    q = np.asarray(joints_rad, dtype=np.float64)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        raise ValueError(f"joints must have shape [N, {N_JOINTS}], got {q.shape}")
    links = link_transforms(robot.dh_table(), q)
    out = np.broadcast_to(robot.base2world, (q.shape[0], 4, 4)).copy()
    for i in range(N_JOINTS):  # six matrix products per batch, vectorised over N
        out = out @ links[:, i]
    return out @ robot.tool2flange


def pose_from_transform(t: ArrayLike) -> FloatArray:
    """[N, 6] x, y, z, roll, pitch, yaw from transforms [N, 4, 4] (the seed's Euler extraction)."""
    t = np.asarray(t, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], rpy_from_matrix(t[..., :3, :3])], axis=-1)


def forward_pose(robot: Robot, joints_rad: ArrayLike) -> FloatArray:
    """[N, 6] end-effector pose (world) for joints [N, 6]; rows with NaN joints give NaN."""
    q = np.asarray(joints_rad, dtype=np.float64)
    return pose_from_transform(tool2world(robot, q))
