"""pipeline.simulate.effects: the hard scene's pieces (exposure gain, table, jaw occlusion) against their geometry."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.simulate.camera import d435_camera
from pipeline.simulate.effects import (
    SceneEffects,
    jaw_cover,
    jaw_offset_for,
    led_emission_patch,
    smooth_gain,
    table_coverage,
)


def test_scene_effects_reject_bad_options() -> None:
    with pytest.raises(ValueError, match="exposure_gain"):
        SceneEffects(exposure_gain=(1.5, 0.5))
    with pytest.raises(ValueError, match="occlusion_fraction"):
        SceneEffects(occlusion_fraction=1.0)


def test_the_exposure_gain_stays_in_its_bounds_spans_them_and_changes_slowly():
    t = np.arange(0, 20.0, 1 / 30)
    assert np.array_equal(smooth_gain(t, None, np.random.default_rng(0)), np.ones(len(t)))
    gain = smooth_gain(t, (0.6, 1.6), np.random.default_rng(0))
    assert gain.min() >= 0.6 and gain.max() <= 1.6 and gain.max() - gain.min() > 0.6
    assert np.abs(np.diff(gain)).max() < 0.05  # periods of 1.2 s and more: no frame-to-frame flicker


@pytest.mark.parametrize("fraction", [0.15, 0.3, 0.5])
def test_the_jaw_at_its_offset_hides_the_asked_share_of_the_leds_light(fraction):
    radius, angle = 3.0, 0.7
    bounds = (-30, 31, -30, 31)
    light = led_emission_patch(bounds, np.array([[0.0, 0.0]]), radius, 1.0).sum(axis=2)
    offset = jaw_offset_for(fraction, radius, angle)
    cover = jaw_cover(bounds, (0.0, 0.0), angle, offset, reach_px=60.0)
    assert (light * cover).sum() / light.sum() == pytest.approx(fraction, abs=0.03)
    assert jaw_offset_for(0.1, radius, angle) > jaw_offset_for(0.5, radius, angle)  # more hidden: edge closer in
    near = jaw_cover(bounds, (0.0, 0.0), angle, -100.0, reach_px=5.0)  # the edge beyond: only the reach limits it
    assert near[30, 30] == 1.0 and near[30, 36] == 0.0


def test_a_camera_looking_down_sees_the_table_up_to_its_far_edge_and_one_looking_up_none():
    down = d435_camera(160, 120, (0.0, 0.0, 1.0), (0.0, np.pi / 2, 0.0))  # image rows run towards -x
    cover = table_coverage(down, table_z=0.0, far_x=0.0)
    cy = round(float(down.K[1, 2]))
    assert np.all(cover[cy + 2 :] == 1.0) and np.all(cover[: cy - 1] == 0.0)
    assert np.all((cover[cy - 1 : cy + 2] >= 0.0) & (cover[cy - 1 : cy + 2] <= 1.0))
    up = d435_camera(160, 120, (0.0, 0.0, 1.0), (0.0, -np.pi / 2, 0.0))
    assert not table_coverage(up, table_z=0.0, far_x=5.0).any()
