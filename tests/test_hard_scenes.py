"""The detector, its cross-frame checks and the sync on hard scenes (issue 12), against the simulator's truth.

Hard scenes (``SceneEffects.hard()``, 320x240, JPEG q75): a textured room with a bright table, a saturating
LED under auto-exposure 0.5-1.5x, motion blur over a 20 ms exposure, the LED's reflection in the table (also
while the LED is hidden), a gripper jaw over part of the LED, a static false LED (a glint on a red object)
and 0.5 mrad encoder noise. Thresholds are about twice the level measured on these seeds (the issue's
target where that is tighter); ``bench/bench_hard_scenes.py`` prints the same figures per effect. The
detector is the pipeline's: the LED tracker over each scene's frames in order.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from frames import pandas_of
from led_scenes import SceneRenderer, hard_figures, hard_scene

from pipeline.simulate.effects import led_emission_patch
from pipeline.simulate.render import _blend_disk, draw_scene
from pipeline.vision.detect import DetectParams, LedTracker, cross_frame_checks, detect_led

SEEDS = (2, 3, 6)
NS = 1_000_000_000


@pytest.fixture(scope="module")
def scenes() -> pd.DataFrame:
    return pd.concat([hard_scene(seed, duration_s=4.0)[0] for seed in SEEDS], ignore_index=True)


@pytest.fixture(scope="module")
def figures(scenes: pd.DataFrame) -> dict[str, float]:
    return hard_figures(scenes)


def test_the_scenes_hold_every_effect(figures: dict[str, float]) -> None:
    assert figures["reflection_hidden_led_frames"] >= 10
    assert figures["occluded_frames"] >= 20
    assert figures["blur_frames"] >= 20
    assert figures["edge_frames"] >= 20
    assert figures["static_false_rejected"] >= 20


def test_unoccluded_led_is_sub_tenth_pixel_and_sub_millimetre(figures: dict[str, float]) -> None:
    assert figures["px_median"] <= 0.1
    assert figures["px_p95"] <= 0.3
    assert figures["xyz_median_mm"] <= 0.3
    assert figures["xyz_p95_mm"] <= 0.7


def test_reflection_is_never_taken_for_the_led(scenes: pd.DataFrame, figures: dict[str, float]) -> None:
    assert figures["reflection_taken"] == 0
    hidden_with_reflection = scenes["reflection_visible"] & ~scenes["led_visible"]
    assert not scenes.loc[hidden_with_reflection, "found"].any()


def test_every_occluded_frame_is_flagged_and_no_other(figures: dict[str, float]) -> None:
    assert figures["occluded_flagged_share"] == 1.0  # led_occluded, or led_not_found when too much is hidden
    assert figures["occluded_not_found"] <= 2
    assert figures["unoccluded_flagged"] == 0


def test_exposure_blur_and_background_edges_keep_the_led_accurate(figures: dict[str, float]) -> None:
    assert figures["exposure_recall"] >= 0.98  # measured 0.99: one frame, 44 % under the jaw, not found
    assert figures["exposure_low_px_p95"] <= 0.25
    assert figures["exposure_high_px_p95"] <= 0.3
    assert figures["blur_px_p95"] <= 0.3
    assert figures["edge_px_p95"] <= 0.3


def test_static_false_led_is_rejected_and_the_led_taken_instead(scenes: pd.DataFrame) -> None:
    visible = scenes["led_visible"]
    assert not (~visible & scenes["found"]).any()  # the false LED does not stand in for a hidden LED
    assert scenes.loc[visible & (scenes["occluded_fraction"] == 0), "found"].all()
    assert (scenes.loc[visible & scenes["found"], "px_err"] < 3.0).all()  # ... nor for a visible one


def test_statuses_match_truth_per_reason(figures: dict[str, float]) -> None:
    for reason in ("led_not_found", "depth_invalid", "no_joint_state", "accepted"):
        assert figures[f"recall_{reason}"] >= 0.99, reason
    assert figures["accepted_precision"] >= 0.99


def test_tracking_is_no_worse_than_searching_every_frame_in_full() -> None:
    """The same hard scene through the tracker and through detect_led on every frame: no figure gets worse
    (measured on seeds 2, 3, 6: identical or better, e.g. exposure recall 0.99 -> 1.0, one 44 %-occluded
    frame found and flagged instead of lost), and most frames are searched only in the tracker's window."""
    params = DetectParams()
    tracker = LedTracker(params)
    tracked = hard_figures(hard_scene(3, duration_s=3.0, detector=tracker.detect, fk_hints=True)[0])
    full = hard_figures(hard_scene(3, duration_s=3.0, detector=lambda rgb: detect_led(rgb, params))[0])
    for name in ("px_median", "px_p95", "xyz_median_mm", "xyz_p95_mm", "blur_px_p95", "edge_px_p95"):
        assert tracked[name] <= full[name] + 0.01, name
    for name in ("reflection_taken", "false_led_on_hidden", "unoccluded_flagged", "occluded_not_found"):
        assert tracked[name] <= full[name], name
    recalls = ("occluded_flagged_share", "exposure_recall", "accepted_precision", "recall_accepted")
    recalls += ("recall_depth_invalid",)
    for name in recalls:
        assert tracked[name] >= full[name], name
    assert tracker.tracked >= 0.6 * tracked["frames"]


def test_without_the_contrast_test_a_reflection_on_the_table_passes_as_an_led() -> None:
    """The mechanism the reflection figures rest on: a dim white spot with a red rim on a bright table
    has a core and a halo, and only the local contrast of its lowest channel tells it from the LED."""
    rng = np.random.default_rng(5)
    scenes = SceneRenderer(320, 240, 5)
    frame = scenes.color(rng, None).astype(np.float64)
    frame[120:, :] = 95.0 + rng.normal(0, 3, frame[120:].shape)  # a bright table
    spot = np.zeros_like(frame)
    bounds = (140, 180, 150, 190)
    light = led_emission_patch(bounds, np.array([[160.3, 170.6]]), 2.7, 0.45)
    spot[150:190, 140:180] = light
    image = np.clip(np.rint(frame + spot), 0, 255).astype(np.uint8)
    assert detect_led(image, DetectParams(core_min_contrast=0.0)).found
    assert not detect_led(image, DetectParams()).found


def test_centroid_beside_a_step_edge_is_not_pulled_to_the_bright_side() -> None:
    rng = np.random.default_rng(7)
    scenes = SceneRenderer(320, 240, 7)
    errors = []
    for k in range(12):
        frame = scenes.color(rng, None).astype(np.float64)
        uv = (150.0 + rng.uniform(0, 1), 120.0 + rng.uniform(0, 1))
        edge_col = int(uv[0]) + 3 + k % 3  # a wall 3-5 px right of the LED, 60 levels brighter
        frame[:, edge_col:] += 60.0
        image = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
        image = draw_scene(image, uv, led_radius_px=1.6)
        det = detect_led(image, DetectParams())
        assert det.found
        errors.append(math.hypot(det.u - uv[0], det.v - uv[1]))
    assert np.max(errors) <= 0.2


def test_a_jaw_over_the_led_is_flagged_and_a_clear_led_is_not() -> None:
    rng = np.random.default_rng(9)
    scenes = SceneRenderer(320, 240, 9)
    for k in range(6):
        uv = (100.0 + 20 * k + rng.uniform(0, 1), 110.0 + rng.uniform(0, 1))
        clear = scenes.color(rng, uv, 2.0)
        assert not detect_led(clear, DetectParams()).occluded
        covered = clear.copy()
        _blend_disk(covered, uv[0] + 5.5, uv[1] + 1.0, 4.0, np.array([5.0, 5.0, 6.0]))
        det = detect_led(covered, DetectParams())
        assert det.found and det.occluded and det.asymmetry > DetectParams().occlusion_max_asymmetry


def _track(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / 30.0
    u = 100.0 + 40.0 * np.sin(t)
    v = 80.0 + 10.0 * t
    return u, v, (1_700_000_000 * NS + np.round(t * NS)).astype(np.int64)


def test_cross_frame_checks_reject_a_static_site_seen_beside_the_moving_led() -> None:
    u, v, stamps = _track(90)
    found = np.ones(90, dtype=bool)
    alt_u, alt_v = np.full(90, np.nan), np.full(90, np.nan)
    false_frames = np.arange(10, 40)  # the false LED wins here, the LED is the runner-up
    alt_u[false_frames], alt_v[false_frames] = u[false_frames], v[false_frames]
    u2, v2 = u.copy(), v.copy()
    u2[false_frames], v2[false_frames] = 200.0, 30.0
    alt_u[50:60], alt_v[50:60] = 200.0, 30.0  # ... and is the runner-up here
    hidden = np.arange(70, 75)  # the LED hidden: only the false LED is seen
    found_hidden = found.copy()
    u2[hidden], v2[hidden] = 200.0, 30.0
    result = cross_frame_checks(u2, v2, found_hidden, stamps, DetectParams(), alt_u, alt_v)
    assert result.static_false[false_frames].all() and result.static_false[hidden].all()
    np.testing.assert_allclose(result.u[false_frames], u[false_frames])
    assert not result.found[hidden].any()
    assert result.found.sum() == 90 - len(hidden)
    assert not result.jump.any()


def test_cross_frame_checks_keep_a_dwelling_led_and_mark_a_jump() -> None:
    n = 60
    u, v = np.full(n, 150.0), np.full(n, 90.0)  # a dwell: a static site, but nothing moves beside it
    u[30:] = np.linspace(150.0, 180.0, n - 30)
    _, _, stamps = _track(n)
    found = np.ones(n, dtype=bool)
    u[45] += 15.0  # one frame off the smooth move
    result = cross_frame_checks(u, v, found, stamps, DetectParams())
    assert not result.static_false.any() and result.found.all()
    assert result.jump.tolist() == [i == 45 for i in range(n)]


def test_a_hard_recording_through_the_pipeline_matches_its_truth(tmp_path) -> None:
    """End to end (simulate_session -> process_recording): the wired checks and flags reach samples."""
    from pipeline.params import load_params
    from pipeline.run.recording import process_recording
    from pipeline.simulate import SceneEffects, SimConfig, simulate_session

    config = SimConfig(
        duration_s=4.0,
        seed=2,
        width=320,
        height=240,
        color_encoding="jpeg",
        jpeg_quality=75,
        effects=SceneEffects.hard(),
    )
    result = simulate_session(tmp_path / "hard.mcap", config)
    params = load_params("params.yaml")
    samples = pandas_of(process_recording(result.recording, params, params.load_robot()).samples)
    m = samples.merge(pd.read_parquet(result.truth), on="stamp_ns", suffixes=("", "_true"), validate="one_to_one")
    occluded = m["occluded_fraction"] > 0
    assert occluded.sum() >= 5
    assert (m.loc[occluded, "led_occluded"] | (m.loc[occluded, "status"] == "led_not_found")).all()
    assert not m.loc[~occluded, "led_occluded"].any()
    assert (m.loc[~m["led_visible"], "status"] == "led_not_found").all()  # neither reflection nor false LED
    clear = m["led_visible"] & ~occluded & m["led_u"].notna()
    err = np.hypot(
        m.loc[clear, "led_u"] - m.loc[clear, "led_u_true"], m.loc[clear, "led_v"] - m.loc[clear, "led_v_true"]
    )
    assert len(err) >= 80 and np.percentile(err, 95) <= 0.3
    m = m[~m["near_gate"]]
    for reason in ("led_not_found", "depth_invalid", "accepted"):
        rows = m["expected_status"] == reason
        assert (m.loc[rows, "status"] == reason).mean() >= 0.99, reason
    assert not ((m["expected_status"] != "accepted") & (m["status"] == "accepted")).any()
