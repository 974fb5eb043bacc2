"""pipeline.geometry.kinematics: FK against an independent implementation (scipy rotations, one frame at a time)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.kinematics import forward_pose, tool2world
from pipeline.geometry.robot import load_robot
from pipeline.geometry.transforms import matrix_from_rpy, transform_from_xyz_rpy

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
