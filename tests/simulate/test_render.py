"""pipeline.simulate.render: the LED blob lands where its truth says, glints and distractors, the depth image."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.simulate.render import Distractor, led_blob_centroid, render_color, render_depth


def test_rendered_led_centroid_equals_its_true_subpixel_position() -> None:
    rng = np.random.default_rng(7)
    for _ in range(60):
        u, v = rng.uniform(15, 409), rng.uniform(15, 225)
        rgb = render_color(424, 240, (u, v), rng, led_radius_px=rng.uniform(1.5, 4.0))
        cu, cv = led_blob_centroid(rgb, (u + rng.uniform(-1, 1), v + rng.uniform(-1, 1)))
        assert abs(cu - u) < 0.1 and abs(cv - v) < 0.1


def test_rendered_led_has_a_saturated_white_core_inside_a_red_halo() -> None:
    rng = np.random.default_rng(1)
    rgb = render_color(424, 240, (200.3, 120.6), rng)
    core = rgb[121, 200].astype(int)
    assert core.min() >= 230
    halo = rgb[121, 206].astype(int)
    assert halo[0] > 1.35 * max(halo[1], halo[2]) and halo[0] > 60
    assert rgb.shape == (240, 424, 3) and rgb.dtype == np.uint8
    assert np.median(rgb[:50, :50]) < 30


def test_frames_without_led_have_no_bright_pixel() -> None:
    rng = np.random.default_rng(2)
    rgb = render_color(424, 240, None, rng, distractors=[Distractor("dull_red", 100, 100, 8)])
    assert rgb.max(axis=2).max() < 200
    red = rgb[100, 100].astype(int)
    assert red[0] > 2 * red[1] and red[0] < 200


def test_glint_is_bright_white_without_red_halo() -> None:
    rng = np.random.default_rng(3)
    rgb = render_color(424, 240, None, rng, distractors=[Distractor("glint", 50.2, 60.7, 1.5)])
    assert rgb[61, 50].min() > 200
    ring = rgb[61, 54].astype(int)
    assert ring[0] < 1.2 * max(ring[1], ring[2]) + 5


def test_distractor_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError, match="kind"):
        Distractor("laser", 1.0, 1.0, 2.0)


def test_depth_patch_at_the_led_has_the_led_depth_and_holes_zero_it() -> None:
    rng = np.random.default_rng(4)
    depth = render_depth(424, 240, (100.4, 80.6), 0.52, rng, noise_m=0.001)
    assert depth.dtype == np.float32 and depth.shape == (240, 424)
    assert abs(float(np.median(depth[80:82, 99:102])) - 0.52) < 0.003
    assert abs(float(np.median(depth[200:, 300:])) - 1.6) < 0.1
    holed = render_depth(424, 240, (100.4, 80.6), 0.52, rng, hole=True)
    assert np.all(holed[78:84, 98:103] == 0.0)
    assert abs(float(np.median(holed[80:82, 112:114])) - 0.52) < 0.01
