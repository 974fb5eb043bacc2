"""FK against an independent implementation, and the seed's Euler extraction including its gimbal branch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.kinematics import forward_pose, tool2world
from pipeline.geometry.robot import load_robot
from pipeline.geometry.transforms import (
    matrix_from_quaternion,
    matrix_from_rpy,
    rpy_from_matrix,
    transform_from_xyz_rpy,
)

ROBOTS = ["robots/hex7bot_left.yaml", "robots/hex7bot_right.yaml"]


def _independent_fk(robot, q: np.ndarray) -> np.ndarray:
    """Product of 4x4 matrices built from scipy rotations, one frame at a time."""

    def rot(axis: str, angle: float) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler(axis, angle).as_matrix()
        return t

    def trans(x: float, y: float, z: float) -> np.ndarray:
        t = np.eye(4)
        t[:3, 3] = (x, y, z)
        return t

    base = np.eye(4)
    base[:3, :3] = Rotation.from_euler("xyz", robot.to_dict()["base"]["rpy"]).as_matrix()
    base[:3, 3] = robot.to_dict()["base"]["xyz"]
    t = base
    for j, angle in zip(robot.joints, q, strict=True):
        t = t @ rot("x", j.alpha) @ trans(j.a, 0, 0) @ rot("z", angle + j.offset) @ trans(0, 0, j.d)
    return t @ robot.tool2flange


@pytest.mark.parametrize("robot_file", ROBOTS)
def test_fk_equals_an_independent_matrix_product_to_1e_9_m(robot_file):
    robot = load_robot(robot_file)
    rng = np.random.default_rng(7)
    q = rng.uniform(robot.lower, robot.upper, size=(200, 6))
    ours = tool2world(robot, q)
    theirs = np.stack([_independent_fk(robot, row) for row in q])
    assert np.max(np.abs(ours[:, :3, 3] - theirs[:, :3, 3])) < 1e-9
    assert np.max(np.abs(ours[:, :3, :3] - theirs[:, :3, :3])) < 1e-9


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


def test_forward_pose_columns_are_position_then_seed_euler_angles():
    robot = load_robot(ROBOTS[0])
    q = np.zeros((1, 6))
    t = tool2world(robot, q)[0]
    pose = forward_pose(robot, q)[0]
    assert np.allclose(pose[:3], t[:3, 3])
    assert np.allclose(matrix_from_rpy(pose[3:]), t[:3, :3], atol=1e-12)


def test_base_and_tool_transforms_compose_as_base_links_tool():
    robot = load_robot(ROBOTS[0])
    shifted = transform_from_xyz_rpy([0.1, 0.0, 0.0], [0, 0, 0]) @ robot.base2world
    moved = type(robot)(robot.name, robot.joints, robot.tool2flange, shifted)
    q = np.full((3, 6), 0.2)
    assert np.allclose(tool2world(moved, q)[:, :3, 3] - tool2world(robot, q)[:, :3, 3], [0.1, 0, 0])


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
