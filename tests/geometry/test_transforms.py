"""pipeline.geometry.transforms: the seed's Euler extraction including its gimbal branch, quaternions, and the
``a2b`` transforms (inverse, composition, the optical frame's rotation), against scipy and hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.transforms import (
    apply_transform,
    invert_transform,
    matrix_from_quaternion,
    matrix_from_rpy,
    optical2link_transform,
    rpy_from_matrix,
    transform_from_quaternion,
    transform_from_xyz_rpy,
)


def test_rpy_round_trips_through_the_rotation_matrix_away_from_gimbal_lock():
    rng = np.random.default_rng(1)
    rpy = np.column_stack(
        [rng.uniform(-np.pi, np.pi, 500), rng.uniform(-1.5, 1.5, 500), rng.uniform(-np.pi, np.pi, 500)]
    )
    back = rpy_from_matrix(matrix_from_rpy(rpy))
    assert np.allclose(back, rpy, atol=1e-12)
    # R = Rz(yaw) Ry(pitch) Rx(roll) is scipy's extrinsic "xyz"
    assert np.allclose(matrix_from_rpy(rpy), Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-12)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_gimbal_branch_follows_the_seed_pitch_plus_minus_half_pi(pitch):
    r = matrix_from_rpy([0.3, pitch, 0.0])
    roll, p, yaw = rpy_from_matrix(r)
    assert p == pytest.approx(pitch)
    assert yaw == 0.0
    # the seed's branch: roll = -atan2(R01, R11). It rebuilds R at pitch = -pi/2; at +pi/2 it returns the
    # opposite roll (a sign slip in the seed, kept because the CONTRACT fixes the seed's extraction).
    assert roll == pytest.approx(-np.arctan2(r[0, 1], r[1, 1]))
    assert roll == pytest.approx(0.3 if pitch < 0 else -0.3)


def test_quaternion_matrix_equals_scipy_rotation_including_unnormalised_and_negated():
    rng = np.random.default_rng(7)
    quats = rng.normal(size=(200, 4)) * rng.uniform(0.1, 5.0, size=(200, 1))  # not unit length
    for q in quats:
        expected = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(matrix_from_quaternion(q), expected, atol=1e-12)
        np.testing.assert_allclose(matrix_from_quaternion(-q), expected, atol=1e-12)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [0, 0, 1]])
def test_quaternion_without_rotation_is_a_value_error(bad):
    with pytest.raises(ValueError, match="quaternion"):
        matrix_from_quaternion(bad)


def _random_transforms(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    out[:, :3, 3] = rng.uniform(-2.0, 2.0, (n, 3))
    return out


def test_the_inverse_of_a2b_is_b2a_and_transforms_compose_in_frame_order():
    a2b, b2c = _random_transforms(50, 3), _random_transforms(50, 4)
    b2a = invert_transform(a2b)
    assert np.allclose(b2a @ a2b, np.eye(4), atol=1e-12) and np.allclose(a2b @ b2a, np.eye(4), atol=1e-12)
    assert np.allclose(b2a, np.linalg.inv(a2b), atol=1e-12)
    points_a = np.random.default_rng(5).normal(size=(20, 3))
    a2c = b2c[0] @ a2b[0]
    assert np.allclose(apply_transform(a2c, points_a), apply_transform(b2c[0], apply_transform(a2b[0], points_a)))
    homogeneous = np.c_[points_a, np.ones(20)] @ a2b[0].T
    assert np.allclose(apply_transform(a2b[0], points_a), homogeneous[:, :3], atol=1e-12)


def test_transforms_from_a_translation_and_a_rotation_put_them_where_ros_does():
    t = transform_from_xyz_rpy([1.0, 2.0, 3.0], [0.0, 0.0, np.pi / 2])  # a quarter turn about z, then shifted
    assert np.allclose(apply_transform(t, [1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-12)
    q = Rotation.from_euler("z", np.pi / 2).as_quat()  # x, y, z, w: ROS order, as scipy's
    assert np.allclose(transform_from_quaternion([1.0, 2.0, 3.0], q), t, atol=1e-12)
    with pytest.raises(ValueError, match=r"xyz must have shape \[3\]"):
        transform_from_xyz_rpy([1.0, 2.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"rpy must have shape \[\.\.\., 3\]"):
        matrix_from_rpy([0.0, 0.0])


def test_the_optical_frame_looks_along_the_links_x_with_its_x_right_and_y_down():
    optical2link = optical2link_transform()
    assert np.allclose(apply_transform(optical2link, [0.0, 0.0, 1.0]), [1.0, 0.0, 0.0])  # z forward -> x forward
    assert np.allclose(apply_transform(optical2link, [1.0, 0.0, 0.0]), [0.0, -1.0, 0.0])  # x right -> -y (y left)
    assert np.allclose(apply_transform(optical2link, [0.0, 1.0, 0.0]), [0.0, 0.0, -1.0])  # y down -> -z (z up)
    # REP 103's rpy for it
    assert np.allclose(optical2link[:3, :3], matrix_from_rpy([-np.pi / 2, 0.0, -np.pi / 2]), atol=1e-12)


def test_skew_is_the_cross_product():
    from pipeline.geometry.transforms import skew

    rng = np.random.default_rng(3)
    v, w = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    assert np.allclose(np.einsum("nij,nj->ni", skew(v), w), np.cross(v, w))
    assert np.allclose(skew(v[0]), -skew(v[0]).T)
