"""Depth at the LED (robust window statistic, holes, silhouettes) and deprojection, against truth."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from led_scenes import SceneRenderer, camera_model, led_radius_px

from pipeline.errors import ConfigError, DataError
from pipeline.params import load_params
from pipeline.records import CameraModel
from pipeline.simulate.render import render_depth
from pipeline.vision.depth import (
    DepthParams,
    depth_at_pixel,
    depth_from_window,
    depth_window,
    depths_from_windows,
    optical_from_pixels,
    window_origin,
)
from pipeline.vision.detect import DetectParams, detect_led

ROOT = Path(__file__).resolve().parents[2]
PARAMS = DepthParams()


def test_depth_params_come_from_params_yaml_and_are_validated() -> None:
    assert DepthParams.from_mapping(load_params(ROOT / "params.yaml").section("depth")) == DepthParams()
    with pytest.raises(ConfigError, match="unknown key depth"):
        DepthParams.from_mapping({"window": 3})
    with pytest.raises(ConfigError, match="min_valid_fraction"):
        DepthParams(min_valid_fraction=0.0)
    with pytest.raises(ConfigError, match="min_m"):
        DepthParams(min_m=2.0, max_m=1.0)


def test_flat_surface_reads_the_same_in_millimetres_and_metres() -> None:
    metres = np.full((40, 50), 0.7321, np.float32)
    millimetres = np.full((40, 50), 732, np.uint16)
    assert depth_at_pixel(metres, 1.0, 20.3, 11.8, PARAMS) == pytest.approx((0.7321, 1.0), abs=1e-6)
    assert depth_at_pixel(millimetres, 0.001, 20.3, 11.8, PARAMS) == pytest.approx((0.732, 1.0))


def test_noisy_patch_depth_is_far_better_than_one_pixel() -> None:
    rng = np.random.default_rng(3)
    errors, single = [], []
    for _ in range(60):
        u, v, z = rng.uniform(20, 300), rng.uniform(20, 220), rng.uniform(0.3, 1.0)
        frame = render_depth(320, 240, (u, v), z, rng, noise_m=0.001)
        depth, fraction = depth_at_pixel(frame, 1.0, u, v, PARAMS)
        assert fraction == 1.0
        errors.append(abs(depth - z))
        single.append(abs(float(frame[round(v), round(u)]) - z))
    assert np.median(errors) < 0.4e-3  # 49 pixels of 1 mm noise
    assert np.median(errors) < 0.4 * np.median(single)


def test_tilted_surface_is_read_at_the_sub_pixel_led_position() -> None:
    rng = np.random.default_rng(9)
    rows, cols = np.indices((40, 40), dtype=np.float64)
    u, v = 20.45, 19.6  # nearest pixel (20, 20): half a pixel off in u, 0.4 in v
    slope = (0.004, -0.003)  # m per pixel: a surface seen at a grazing angle
    frame = (0.6 + slope[0] * (cols - u) + slope[1] * (rows - v) + rng.normal(0, 0.0005, cols.shape)).astype(np.float32)
    frame[18, 19:21] += 0.01  # spikes within the surface's depth range
    depth, fraction = depth_at_pixel(frame, 1.0, u, v, PARAMS)
    assert fraction == 1.0
    assert depth == pytest.approx(0.6, abs=0.3e-3)
    assert abs(np.median(frame[17:24, 17:24]) - 0.6) > 1e-3  # the square's median is a pixel-centre reading


def test_hole_at_the_led_is_depth_invalid() -> None:
    rng = np.random.default_rng(4)
    frame = render_depth(320, 240, (100.4, 80.6), 0.6, rng, hole=True)
    depth, fraction = depth_at_pixel(frame, 1.0, 100.4, 80.6, PARAMS)
    assert math.isnan(depth) and fraction < PARAMS.min_valid_fraction
    # A hole smaller than the window leaves enough of the gripper around it.
    frame = render_depth(320, 240, (100.4, 80.6), 0.6, rng, hole=True, hole_radius_px=1.5)
    depth, fraction = depth_at_pixel(frame, 1.0, 100.4, 80.6, PARAMS)
    assert depth == pytest.approx(0.6, abs=1.5e-3) and PARAMS.min_valid_fraction <= fraction < 1.0


@pytest.mark.parametrize(
    ("gripper", "led", "share"),
    [
        ((slice(None), slice(39, 42)), (40, 30), 21 / 49),  # a 3-pixel-wide part of the gripper
        ((slice(0, 31), slice(0, 41)), (40, 30), 16 / 49),  # the LED on the gripper's corner
        ((slice(None), slice(40, 42)), (40, 30), 14 / 49),  # 2 pixels wide: too little to trust
    ],
    ids=["strip", "corner", "sliver"],
)
def test_window_straddling_the_gripper_silhouette_never_reads_the_wall(
    gripper: tuple[slice, slice], led: tuple[int, int], share: float
) -> None:
    frame = np.full((60, 80), 1.6, np.float32)
    frame[gripper] = 0.5
    u, v = led
    assert np.median(frame[v - 3 : v + 4, u - 3 : u + 4]) == pytest.approx(1.6)  # a plain median: the wall
    depth, fraction = depth_at_pixel(frame, 1.0, u + 0.3, v - 0.2, PARAMS)
    assert fraction == pytest.approx(share)
    if share >= PARAMS.min_valid_fraction:
        assert depth == pytest.approx(0.5)
    else:
        assert math.isnan(depth)


def test_led_pixel_without_depth_takes_the_nearest_well_supported_surface() -> None:
    frame = np.full((60, 80), 1.6, np.float32)
    frame[:, :41] = 0.5  # the gripper on columns <= 40, the wall right of it
    frame[28:33, 39:42] = 0.0  # the LED blinds the sensor around itself
    depth, fraction = depth_at_pixel(frame, 1.0, 40.0, 30.0, PARAMS)
    assert depth == pytest.approx(0.5)
    assert fraction == pytest.approx((28 - 10) / 49)  # 4 gripper columns of 7 rows, less 10 in the hole
    # No gripper depth left in the square, and too little wall to trust: invalid.
    frame[:, 36:42] = 0.0
    depth, fraction = depth_at_pixel(frame, 1.0, 40.0, 30.0, PARAMS)
    assert math.isnan(depth) and fraction == pytest.approx(14 / 49)


def test_flying_pixels_and_out_of_range_depths_are_ignored() -> None:
    rng = np.random.default_rng(5)
    frame = (0.8 + rng.normal(0, 0.001, (50, 50))).astype(np.float32)
    frame[24, 22:28] = np.linspace(0.85, 1.5, 6)  # flying pixels along a silhouette
    frame[27, 25] = 7.5  # beyond max_m
    frame[22, 23] = np.nan
    depth, fraction = depth_at_pixel(frame, 1.0, 25.0, 25.0, PARAMS)
    assert depth == pytest.approx(0.8, abs=0.6e-3)
    assert fraction == pytest.approx((49 - 6 - 1 - 1) / 49)


def test_pixels_off_the_frame_have_no_depth() -> None:
    frame = np.full((30, 40), 0.9, np.float32)
    for u, v in ((-3.0, 10.0), (40.2, 10.0), (10.0, -0.7), (10.0, 30.0), (math.nan, 5.0)):
        depth, fraction = depth_at_pixel(frame, 1.0, u, v, PARAMS)
        assert math.isnan(depth) and fraction == 0.0
        assert depth_window(frame, u, v, 8).size == 0
    # At the very corner 16 of the 49 pixels of the square are on the frame.
    assert depth_at_pixel(frame, 1.0, 0.0, 0.0, PARAMS) == pytest.approx((0.9, 16 / 49))
    depth, fraction = depth_at_pixel(frame, 1.0, 0.0, 0.0, DepthParams(min_valid_fraction=0.4))
    assert math.isnan(depth) and fraction == pytest.approx(16 / 49)


def test_cutting_the_window_first_gives_the_whole_frame_answer() -> None:
    """What ingest does: keep a 17x17 window (NaN-padded where the border clips it), compute later."""
    rng = np.random.default_rng(6)
    frame = np.rint(render_depth(120, 90, (60.0, 45.0), 0.55, rng, patch_radius_px=30.0) * 1000).astype(np.uint16)
    frame[rng.random(frame.shape) < 0.2] = 0  # speckle holes
    for _ in range(200):
        u, v = rng.uniform(-0.5, 119.4), rng.uniform(-0.5, 89.4)
        window = depth_window(frame, u, v, 8)
        u0, v0 = window_origin(u, v, 8)
        padded = np.full((17, 17), np.nan, np.float32)
        padded[: window.shape[0], : window.shape[1]] = window * np.float32(0.001)
        padded[padded <= 0] = np.nan
        expected = depth_at_pixel(frame, 0.001, u, v, PARAMS)
        for got in (
            depth_from_window(window, 0.001, u - u0, v - v0, PARAMS),
            depth_from_window(padded, 1.0, u - u0, v - v0, PARAMS),
        ):
            assert got[1] == pytest.approx(expected[1])
            assert got[0] == pytest.approx(expected[0], abs=1e-6, nan_ok=True)


def test_pinhole_deprojection_by_hand() -> None:
    K = np.array([[600.0, 0.0, 320.0], [0.0, 605.0, 240.0], [0.0, 0.0, 1.0]])
    camera = CameraModel(640, 480, K, np.zeros(5))
    points = optical_from_pixels(np.array([320.0, 380.0]), np.array([240.0, 179.5]), np.array([1.0, 0.5]), camera)
    np.testing.assert_allclose(points, [[0.0, 0.0, 1.0], [0.05, -0.05, 0.5]], atol=1e-12)
    assert optical_from_pixels([], [], [], camera).shape == (0, 3)
    with_nan = optical_from_pixels([np.nan, 320.0], [240.0, 240.0], [1.0, np.nan], camera)
    assert np.isnan(with_nan).all()
    with pytest.raises(ValueError, match="same length"):
        optical_from_pixels([1.0, 2.0], [1.0], [1.0], camera)


def _points_in_view(camera: CameraModel, n: int, rng: np.random.Generator) -> np.ndarray:
    x = rng.uniform(-0.45, 0.45, n)
    y = rng.uniform(-0.33, 0.33, n)
    z = rng.uniform(0.25, 2.5, n)
    return np.stack([x * z, y * z, z], axis=1)


@pytest.mark.parametrize(
    ("model", "coefficients"),
    [
        ("plumb_bob", [0.12, -0.25, 0.0012, -0.0015, 0.09]),
        ("rational_polynomial", [0.3, -0.1, 0.001, 0.002, 0.02, 0.25, -0.05, 0.01]),
        ("equidistant", [0.05, -0.01, 0.003, -0.001]),
    ],
)
def test_distortion_round_trip_through_opencv_projection(model: str, coefficients: list[float]) -> None:
    rng = np.random.default_rng(7)
    base = camera_model(640, 480)
    camera = CameraModel(640, 480, base.K, np.asarray(coefficients), distortion_model=model)
    points = _points_in_view(camera, 500, rng)
    zero = np.zeros(3)
    if model == "equidistant":
        pixels, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, camera.K, camera.D)
    else:
        pixels, _ = cv2.projectPoints(points, zero, zero, camera.K, camera.D)
    pixels = pixels.reshape(-1, 2)
    back = optical_from_pixels(pixels[:, 0], pixels[:, 1], points[:, 2], camera)
    np.testing.assert_allclose(back, points, atol=1e-6, rtol=0)
    # The distortion matters: ignoring it would be millimetres to centimetres off.
    pinhole = optical_from_pixels(
        pixels[:, 0], pixels[:, 1], points[:, 2], CameraModel(640, 480, camera.K, np.zeros(5))
    )
    assert np.abs(pinhole - points).max() > 1e-3


def test_unknown_distortion_models_are_refused_unless_undistorted() -> None:
    K = camera_model(640, 480).K
    with pytest.raises(DataError, match="distortion model 'kannala'"):
        optical_from_pixels([1.0], [2.0], [1.0], CameraModel(640, 480, K, np.array([0.1, 0, 0, 0]), "kannala"))
    with pytest.raises(DataError, match="4, 5, 8, 12 or 14"):
        optical_from_pixels([1.0], [2.0], [1.0], CameraModel(640, 480, K, np.array([0.1, 0, 0]), "plumb_bob"))
    zero = CameraModel(640, 480, K, np.zeros(5), "inverse_brown_conrady")  # RealSense colour: all zero
    assert np.isfinite(optical_from_pixels([1.0], [2.0], [1.0], zero)).all()


def _naive_optical(rgb: np.ndarray, depth_mm: np.ndarray, camera: CameraModel) -> np.ndarray:
    """The old online node: the single brightest red pixel (integer) and the one depth pixel under it."""
    red, green, blue = cv2.split(rgb)
    _, _, _, (u, v) = cv2.minMaxLoc(cv2.subtract(red, cv2.max(green, blue)))
    return optical_from_pixels([u], [v], [depth_mm[v, u] * 0.001], camera)[0]


@pytest.mark.parametrize(("width", "height", "jpeg"), [(640, 480, False), (640, 480, True), (424, 240, True)])
def test_led_3d_position_is_sub_millimetre_and_beats_the_naive_node(width: int, height: int, jpeg: bool) -> None:
    """Detector + depth on rendered frames (1 mm depth noise, 16UC1 mm), against the deprojection of the
    true pixel at the true depth."""
    rng = np.random.default_rng(8 + width + jpeg)
    camera = camera_model(width, height)
    scenes = SceneRenderer(width, height, 8)
    detect_params = DetectParams()
    errors, naive = [], []
    for _ in range(120):
        u, v, z = rng.uniform(10, width - 11), rng.uniform(10, height - 11), rng.uniform(0.3, 1.0)
        rgb = scenes.color(rng, (u, v), led_radius_px(width, z), jpeg=jpeg)
        depth_mm = np.rint(render_depth(width, height, (u, v), z, rng, noise_m=0.001) * 1000).astype(np.uint16)
        truth = optical_from_pixels([u], [v], [z], camera)[0]
        det = detect_led(rgb, detect_params)
        assert det.found
        window = depth_window(depth_mm, det.u, det.v, 8)  # what ingest keeps
        u0, v0 = window_origin(det.u, det.v, 8)
        depth, _ = depth_from_window(window, 0.001, det.u - u0, det.v - v0, PARAMS)
        errors.append(np.linalg.norm(optical_from_pixels([det.u], [det.v], [depth], camera)[0] - truth))
        naive.append(np.linalg.norm(_naive_optical(rgb, depth_mm, camera) - truth))
    errors_mm, naive_mm = np.asarray(errors) * 1e3, np.asarray(naive) * 1e3
    assert np.median(errors_mm) <= 1.0
    assert np.percentile(errors_mm, 95) <= 2.5
    assert np.median(naive_mm) >= 1.0
    assert np.median(naive_mm) >= 3.0 * np.median(errors_mm)


def _window_cases(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """17x17 metre windows (NaN invalid) of what the LED sees: tilted planes with noise, silhouettes
    against a wall, holes, flying pixels, out-of-range depths, a clipped border; and LED positions that
    include off-window, NaN and half-pixel ones."""
    side = 17
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float64)
    windows = np.empty((n, side, side), np.float32)
    for k in range(n):
        z = 0.4 + 1.5 * rng.random() + rng.normal(0, 0.01) * (xx - 8) + rng.normal(0, 0.01) * (yy - 8)
        z = z + rng.normal(0, rng.choice([0.0, 0.0005, 0.002]), z.shape)
        if rng.random() < 0.4:  # silhouette: a wall behind part of the window
            edge = rng.integers(3, 14)
            z[:, edge:] = z[:, edge:] + rng.choice([0.01, 0.05, 0.4])
        if rng.random() < 0.4:  # holes
            z[rng.random(z.shape) < rng.choice([0.2, 0.6, 0.95])] = np.nan
        if rng.random() < 0.2:  # flying pixels and out-of-range depths
            z[rng.random(z.shape) < 0.1] = rng.choice([0.05, 5.0, 0.0])
        if rng.random() < 0.1:  # the frame's border: padded window
            z[:, : rng.integers(1, 9)] = np.nan
        if rng.random() < 0.05:  # one valid row or column: no plane is determined
            line = np.full(z.shape, np.nan)
            line[8, :] = z[8, :]
            z = line if rng.random() < 0.5 else line.T
        windows[k] = z
    u = 8 + rng.uniform(-1.5, 1.5, n)
    v = 8 + rng.uniform(-1.5, 1.5, n)
    u[rng.random(n) < 0.05] = rng.choice([-3.0, 20.0, np.nan])
    v[rng.random(n) < 0.03] = 8.5  # a half pixel: rounding must agree
    u[rng.random(n) < 0.05] = rng.uniform(-0.4, 2.0)  # near the window's edge: clipped square
    return windows, u, v


@pytest.mark.parametrize(
    ("window_px", "min_valid_fraction"), [(0, 0.3), (1, 0.3), (3, 0.3), (3, 0.05), (5, 0.3), (5, 0.05)]
)
def test_depths_from_windows_equal_the_one_window_function(window_px: int, min_valid_fraction: float) -> None:

    params = DepthParams(window_px=window_px, min_valid_fraction=min_valid_fraction)
    windows, u, v = _window_cases(np.random.default_rng(window_px), 600)
    depth, fraction = depths_from_windows(windows, 1.0, u, v, params)
    expected = np.array([depth_from_window(w, 1.0, a, b, params) for w, a, b in zip(windows, u, v, strict=True)])
    np.testing.assert_array_equal(fraction, expected[:, 1])
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(expected[:, 0]))
    np.testing.assert_allclose(depth, expected[:, 0], rtol=0, atol=1e-12, equal_nan=True)
    # the cases cover every branch: invalid, too little valid, median fallback and plane
    assert np.isnan(depth).sum() > 20 and np.isfinite(depth).sum() > 300


def test_depths_from_windows_of_uint16_millimetres() -> None:

    windows, u, v = _window_cases(np.random.default_rng(7), 200)
    mm = np.nan_to_num(windows * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
    depth, fraction = depths_from_windows(mm, 0.001, u, v, PARAMS)
    expected = np.array([depth_from_window(w, 0.001, a, b, PARAMS) for w, a, b in zip(mm, u, v, strict=True)])
    np.testing.assert_array_equal(fraction, expected[:, 1])
    np.testing.assert_allclose(depth, expected[:, 0], rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize(
    "model, dist",
    [
        ("plumb_bob", (0.0,) * 5),
        ("plumb_bob", (0.12, -0.25, 0.001, -0.002, 0.08)),
        ("equidistant", (0.05, -0.01, 0.002, 0.0)),
    ],
)
def test_pixels_from_optical_inverts_the_deprojection(model: str, dist) -> None:
    from pipeline.records import CameraModel
    from pipeline.vision.depth import optical_from_pixels, pixels_from_optical

    K = np.array([[608.0, 0.0, 321.0], [0.0, 607.0, 242.0], [0.0, 0.0, 1.0]])
    cam = CameraModel(width=640, height=480, K=K, D=np.asarray(dist, float), distortion_model=model)
    rng = np.random.default_rng(3)
    u, v, z = rng.uniform(40, 600, 200), rng.uniform(40, 440, 200), rng.uniform(0.3, 1.5, 200)
    uv = pixels_from_optical(optical_from_pixels(u, v, z, cam), cam)
    assert np.abs(uv - np.stack([u, v], axis=1)).max() < 1e-6
    behind = pixels_from_optical(np.array([[0.1, 0.1, -0.5], [np.nan, 0.0, 1.0]]), cam)
    assert np.isnan(behind).all()
