"""pipeline.simulate.camera: the simulated colour camera projects as OpenCV's plumb_bob model does, from the
REP 103 optical frame of its camera_link pose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.simulate.camera import d435_camera

DISTORTION = (0.09, -0.21, 0.0012, -0.0008, 0.07)
POSE = ((0.05, -0.62, 0.48), (0.0, 0.55, 1.45))  # camera_link xyz (m) and rpy (rad): looking down at the arm


def _points_in_front(camera, rng, n=200):
    """World points [n, 3] inside the view, built in the optical frame (x right, y down, z forward)."""
    z = rng.uniform(0.3, 1.5, n)
    xy = rng.uniform(-0.45, 0.45, (n, 2)) * z[:, None]
    optical = np.column_stack([xy, z])
    o2w = camera.optical2world
    return optical @ o2w[:3, :3].T + o2w[:3, 3], z


@pytest.mark.parametrize("distortion", [(0.0,) * 5, DISTORTION])
def test_projection_equals_opencvs_project_points(distortion):
    camera = d435_camera(160, 120, *POSE, distortion=distortion)
    world, z = _points_in_front(camera, np.random.default_rng(4))
    uv, depth = camera.project(world)
    w2o = camera.world2optical
    rvec, _ = cv2.Rodrigues(w2o[:3, :3])
    want, _ = cv2.projectPoints(world.reshape(-1, 1, 3), rvec, w2o[:3, 3], camera.K, np.asarray(distortion))
    assert np.abs(uv - want.reshape(-1, 2)).max() < 1e-6
    assert np.allclose(depth, z, atol=1e-12)


def test_a_point_straight_ahead_of_camera_link_lands_on_the_principal_point():
    camera = d435_camera(160, 120, *POSE, distortion=DISTORTION)
    link2world = camera.camera_link2world
    ahead = link2world[:3, 3] + 0.8 * link2world[:3, 0]  # camera_link's x is forward
    right = ahead - 0.1 * link2world[:3, 1]  # its y is left: minus y is to the right in the image
    up = ahead + 0.1 * link2world[:3, 2]
    uv, depth = camera.project(np.stack([ahead, right, up]))
    assert np.allclose(uv[0], [camera.K[0, 2], camera.K[1, 2]], atol=1e-9) and depth[0] == pytest.approx(0.8)
    assert uv[1, 0] > uv[0, 0] and uv[2, 1] < uv[0, 1]
    assert np.array_equal(camera.P, np.hstack([camera.K, np.zeros((3, 1))]))


def test_intrinsics_scale_with_the_width_and_bad_sizes_are_refused():
    small, full = d435_camera(160, 120, *POSE), d435_camera(640, 480, *POSE)
    assert small.K[0, 0] == pytest.approx(full.K[0, 0] / 4) == pytest.approx(0.95 * 160)
    assert abs(small.K[0, 2] - 79.5) < 1.0 and abs(small.K[1, 2] - 59.5) < 1.0  # near the image centre
    with pytest.raises(ValueError, match="image size must be positive"):
        d435_camera(0, 120, *POSE)
    with pytest.raises(ValueError, match="distortion must be"):
        d435_camera(160, 120, *POSE, distortion=(0.1, 0.2))


def test_in_view_needs_the_depth_range_and_the_margin_from_the_last_pixel_centre():
    camera = d435_camera(160, 120, *POSE)
    uv = np.array([[10.0, 10.0], [9.9, 60.0], [149.0, 60.0], [149.1, 60.0], [80.0, 109.0], [80.0, 60.0]])
    depth = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.2])
    assert camera.in_view(uv, depth, 10.0, (0.25, 0.9)).tolist() == [True, False, True, False, True, False]
