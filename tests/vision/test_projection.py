"""Where FK puts the LED in the image (the tracker's hint), against the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest
from led_scenes import led_projection

from pipeline.geometry.kinematics import tool2world
from pipeline.geometry.transforms import invert_transform
from pipeline.params import CameraParams, Pose
from pipeline.records import CameraModel, TransformEdge
from pipeline.simulate.motion import ArmErrors
from pipeline.simulate.session import SimConfig, plan_session
from pipeline.vision.detect import HINT_WINDOW_SCALE, DetectParams
from pipeline.vision.projection import LedProjection, camera_optical2world, optical2world_from_pose


def _pixel_errors(plan) -> np.ndarray:
    projection = led_projection(plan)
    truth = plan.truth
    joints = truth[[f"true_joint_{i}" for i in range(1, 7)]].to_numpy()
    uv = np.array([projection.pixel(q) or (np.nan, np.nan) for q in joints])
    return np.hypot(uv[:, 0] - truth["led_u"].to_numpy(), uv[:, 1] - truth["led_v"].to_numpy())


def test_the_projection_of_the_true_joints_is_the_simulated_led_pixel() -> None:
    """An arm exactly as its robot file and a /tf_static exactly right: the LED's pixel itself (measured
    3e-14 px). The default simulated arm is off by a few mm and mrad per joint, as a real one: the hint is
    then ~21 px off on 320x240 frames (measured median 21.0, at most 22.8), inside its window."""
    exact = SimConfig(
        duration_s=2.0, seed=21, width=320, height=240, arm_errors=ArmErrors(0, 0, 0, 0, 0), sag_rad_per_m=(0.0,) * 6
    )
    errors = _pixel_errors(plan_session(exact))
    assert np.all(np.isfinite(errors)) and errors.max() < 1e-6
    errors = _pixel_errors(plan_session(SimConfig(duration_s=2.0, seed=21, width=320, height=240)))
    assert np.all(np.isfinite(errors))
    assert errors.max() < HINT_WINDOW_SCALE * DetectParams().track_window_px / 2  # within half the window


def test_no_pixel_behind_the_camera_or_off_the_image(repo_params) -> None:
    robot = repo_params.load_robot()
    K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    q = np.zeros(6)
    led = tool2world(robot, q)[0, :3, 3]
    in_front = np.eye(4)
    in_front[:3, 3] = -led + [0.0, 0.0, 0.5]  # world -> optical: the LED 0.5 m straight ahead
    assert LedProjection(robot, in_front, K, 320, 240).pixel(q) == pytest.approx((160.0, 120.0))
    behind = in_front.copy()
    behind[2, 3] -= 1.0  # the LED 0.5 m behind the camera
    assert LedProjection(robot, behind, K, 320, 240).pixel(q) is None
    aside = in_front.copy()
    aside[0, 3] += 0.5  # 0.5 m to the side at 0.5 m: u = 160 + 300, off a 320 px image
    assert LedProjection(robot, aside, K, 320, 240).pixel(q) is None
    assert LedProjection(robot, in_front, K, 320, 240).pixel([np.nan] * 6) is None


def test_the_hint_takes_the_recordings_camera_pose_else_params(repo_params) -> None:
    """The /tf_static chain when the recording has it, else params' camera.world_to_camera_link, whatever
    camera.source says (ingest does not read it: a calibrated pose is not known yet, and the DVC ingest
    stage does not depend on it)."""
    robot = repo_params.load_robot()
    model = CameraModel(320, 240, np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]), np.zeros(5))
    optical2world = optical2world_from_pose(Pose(xyz=(0.1, 0.2, 0.5), rpy=(0.0, 0.5, 0.1)))
    edges = [TransformEdge(parent="world", child="camera_color_optical_frame", child2parent=optical2world)]
    params_pose = Pose(xyz=(0.0, 0.0, 0.4), rpy=(0.0, 0.0, 0.0))
    for source in ("tf_static", "params", "calibrated"):
        camera = CameraParams(world_to_camera_link=params_pose, source=source)
        hint = LedProjection.for_camera(robot, model, edges, camera)
        np.testing.assert_allclose(hint.world2optical, invert_transform(optical2world), atol=1e-12)
        hint = LedProjection.for_camera(robot, model, [], camera)
        np.testing.assert_allclose(
            hint.world2optical, invert_transform(optical2world_from_pose(params_pose)), atol=1e-12
        )
    # the locate stage's pose for the same inputs follows camera.source
    expected, source, _ = camera_optical2world(
        model, edges, CameraParams(world_to_camera_link=params_pose, source="params")
    )
    assert source == "params"
    np.testing.assert_allclose(expected, optical2world_from_pose(params_pose), atol=1e-12)
