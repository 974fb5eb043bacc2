"""LED detector: sub-pixel accuracy against the renderer's truth, distractors, degenerate frames, params;
the tracker (LedTracker) against truth and against the full-frame search."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from led_scenes import SIZES, SceneRenderer, jpeg_round_trip, led_radius_px, spaced_distractors

from pipeline.errors import ConfigError
from pipeline.params import load_params
from pipeline.simulate.render import Distractor, render_color
from pipeline.vision.detect import DetectParams, LedDetection, LedTracker, detect_led

ROOT = Path(__file__).resolve().parents[2]
PARAMS = DetectParams()


def _led_frames(size: str, jpeg: bool, n: int, seed: int, with_distractors: bool = False):
    """(frame, true (u, v)) pairs: the LED anywhere at least 8 px inside, at 0.3-1.0 m apparent size."""
    width, height = SIZES[size]
    rng = np.random.default_rng(seed)
    scenes = SceneRenderer(width, height, seed)
    for _ in range(n):
        uv = (float(rng.uniform(8, width - 9)), float(rng.uniform(8, height - 9)))
        distractors = spaced_distractors(rng, width, height, int(rng.integers(2, 9)), uv) if with_distractors else ()
        radius = led_radius_px(width, float(rng.uniform(0.3, 1.0)))
        yield scenes.color(rng, uv, radius, distractors, jpeg=jpeg), uv


def _pixel_errors(frames) -> tuple[np.ndarray, int]:
    errors, missed = [], 0
    for frame, (u, v) in frames:
        det = detect_led(frame, PARAMS)
        if det.found:
            errors.append(math.hypot(det.u - u, det.v - v))
        else:
            missed += 1
    return np.asarray(errors), missed


@pytest.mark.parametrize("size", list(SIZES))
@pytest.mark.parametrize(("jpeg", "median_px"), [(False, 0.2), (True, 0.3)], ids=["raw", "jpeg_q90"])
def test_led_is_found_at_sub_pixel_accuracy(size: str, jpeg: bool, median_px: float) -> None:
    n = 150
    errors, missed = _pixel_errors(_led_frames(size, jpeg, n, seed=10 + len(size) + jpeg))
    assert missed <= 0.01 * n
    assert np.median(errors) <= median_px
    assert np.percentile(errors, 95) <= 1.0


@pytest.mark.parametrize("jpeg", [False, True], ids=["raw", "jpeg_q90"])
def test_led_is_picked_among_dull_red_objects_and_glints(jpeg: bool) -> None:
    n = 150
    errors, missed = _pixel_errors(_led_frames("640x480", jpeg, n, seed=21 + jpeg, with_distractors=True))
    assert missed <= 0.01 * n
    assert np.mean(errors <= 1.0) >= 0.99  # the LED, not a distractor, was picked
    assert np.median(errors) <= 0.3


@pytest.mark.parametrize("size", list(SIZES))
def test_frames_with_only_distractors_are_not_found(size: str) -> None:
    width, height = SIZES[size]
    rng = np.random.default_rng(31)
    scenes = SceneRenderer(width, height, 31)
    n, found = 200, 0
    for i in range(n):
        distractors = spaced_distractors(rng, width, height, int(rng.integers(2, 11)), None)
        det = detect_led(scenes.color(rng, None, distractors=distractors, jpeg=i % 2 == 1), PARAMS)
        found += det.found
        assert 0.0 <= det.confidence <= 1.0
    assert found <= 0.01 * n


def test_render_color_frames_are_detected_too() -> None:
    """The renderer's own entry point (fresh noise per frame, distractors), raw and JPEG."""
    rng = np.random.default_rng(41)
    for i in range(12):
        uv = (float(rng.uniform(20, 400)), float(rng.uniform(20, 220)))
        distractors = spaced_distractors(rng, 424, 240, 4, uv)
        frame = render_color(424, 240, uv, rng, led_radius_px=1.7, distractors=distractors)
        det = detect_led(jpeg_round_trip(frame) if i % 2 else frame, PARAMS)
        assert det.found
        assert math.hypot(det.u - uv[0], det.v - uv[1]) < 0.3
        assert det.core_area_px > 0 and det.peak_value >= PARAMS.core_min_value
        assert det.halo_red_ratio >= PARAMS.halo_min_red_ratio


def test_dark_frames_glints_and_dull_red_alone_are_not_the_led() -> None:
    rng = np.random.default_rng(51)
    dark = render_color(320, 240, None, rng)
    glint = render_color(320, 240, None, rng, distractors=[Distractor("glint", 160.3, 120.6, 2.5)])
    big_glint = render_color(320, 240, None, rng, distractors=[Distractor("glint", 160.3, 120.6, 6.0)])
    dull = render_color(320, 240, None, rng, distractors=[Distractor("dull_red", 160.3, 120.6, 25.0)])
    for frame in (dark, glint, big_glint, dull):
        det = detect_led(frame, PARAMS)
        assert not det.found
        assert math.isnan(det.u) and math.isnan(det.v)


def test_hot_pixels_are_not_the_led_and_do_not_disturb_it() -> None:
    rng = np.random.default_rng(61)
    scenes = SceneRenderer(640, 480, 61)
    hot_u, hot_v = rng.integers(0, 640, 60), rng.integers(0, 480, 60)
    for uv in (None, (301.37, 207.81)):
        frame = scenes.color(rng, uv, 2.2)
        frame[hot_v[:40], hot_u[:40]] = 255  # white hot pixels
        frame[hot_v[40:], hot_u[40:]] = (255, 0, 0)  # red hot pixels
        det = detect_led(frame, PARAMS)
        if uv is None:
            assert not det.found
        else:
            assert det.found and math.hypot(det.u - uv[0], det.v - uv[1]) < 0.2


def test_a_glint_beside_the_led_does_not_pull_its_position() -> None:
    rng = np.random.default_rng(71)
    scenes = SceneRenderer(640, 480, 71)
    for offset in (9.0, 12.0, 16.0):
        uv = (250.4, 180.7)
        glint = Distractor("glint", uv[0] + offset, uv[1] - 2.0, 1.5)
        det = detect_led(scenes.color(rng, uv, 2.5, [glint]), PARAMS)
        assert det.found and math.hypot(det.u - uv[0], det.v - uv[1]) < 0.3


def test_led_cut_by_the_frame_border_is_still_found() -> None:
    rng = np.random.default_rng(81)
    scenes = SceneRenderer(424, 240, 81)
    for uv in ((2.3, 120.5), (421.6, 3.2), (200.2, 238.4)):
        det = detect_led(scenes.color(rng, uv, 1.8), PARAMS)
        assert det.found and math.hypot(det.u - uv[0], det.v - uv[1]) < 1.0


def test_mono8_and_grey_frames_have_no_led() -> None:
    rng = np.random.default_rng(91)
    frame = SceneRenderer(320, 240, 91).color(rng, (160.2, 120.3), 2.5)
    grey = frame.max(axis=2)
    for image in (grey, np.repeat(grey[:, :, None], 3, axis=2)):
        det = detect_led(image, PARAMS)
        assert isinstance(det, LedDetection) and not det.found and math.isnan(det.u)


def test_non_image_input_is_refused_with_its_shape() -> None:
    with pytest.raises(ValueError, match=r"HxWx3 uint8.*\(4, 4, 4\)"):
        detect_led(np.zeros((4, 4, 4), np.uint8), PARAMS)
    with pytest.raises(ValueError, match="float32"):
        detect_led(np.zeros((4, 4, 3), np.float32), PARAMS)


def test_confidence_is_the_weakest_evidence_and_half_at_a_threshold() -> None:
    rng = np.random.default_rng(101)
    frame = SceneRenderer(640, 480, 101).color(rng, (330.6, 240.2), 2.5)
    det = detect_led(frame, PARAMS)
    assert det.found and PARAMS.min_confidence <= det.confidence <= 1.0
    # A halo threshold just above what this LED shows: rejected, confidence just under 0.5.
    strict = DetectParams(halo_min_red_ratio=det.halo_red_ratio * 1.05)
    rejected = detect_led(frame, strict)
    assert not rejected.found and 0.4 < rejected.confidence < 0.5
    assert rejected.halo_red_ratio == pytest.approx(det.halo_red_ratio)
    # Asking for more confidence than the evidence gives: not found either.
    assert det.confidence < 1.0
    assert not detect_led(frame, DetectParams(min_confidence=det.confidence + 1e-6)).found
    # A core brighter than the sensor can record: nothing qualifies as a core.
    assert not detect_led(frame, DetectParams(core_min_value=255, core_max_saturation=5)).found


def test_detect_params_come_from_params_yaml_and_are_validated() -> None:
    params = DetectParams.from_mapping(load_params(ROOT / "params.yaml").section("detect"))
    assert params == DetectParams()
    assert DetectParams.from_mapping({"window_px": 9}).window_px == 9
    with pytest.raises(ConfigError, match="unknown key detect"):
        DetectParams.from_mapping({"core_min_valu": 200})
    with pytest.raises(ConfigError, match="halo_min_red_ratio"):
        DetectParams.from_mapping({"halo_min_red_ratio": 0.9})
    with pytest.raises(ConfigError, match="min_confidence"):
        DetectParams(min_confidence=1.5)
    with pytest.raises(ConfigError, match="window_px"):
        DetectParams(window_px=2)
    with pytest.raises(ConfigError, match="track_window_px"):
        DetectParams(track_window_px=8)
    with pytest.raises(ConfigError, match="full_search_every"):
        DetectParams(full_search_every=0)
    assert DetectParams.from_mapping({"track_window_px": 0}).track_window_px == 0


def test_whole_simulated_sessions_match_their_truth() -> None:
    """detect_led frame by frame, and the tracker over the session in order (what ingest runs): both match
    the truth, and the tracker gives the full-frame search's detections while searching most frames only
    in its window (measured: 77-78 of 90 frames tracked, every detection identical, median 0.017 px)."""
    from pipeline.simulate import session  # armpipe's own: a broken simulator fails this test, never skips it

    for width, height, jpeg, seed in ((424, 240, True, 5), (640, 480, False, 6)):
        plan = session.plan_session(session.SimConfig(duration_s=3.0, seed=seed, width=width, height=height))
        renderer = session.FrameRenderer(plan)
        truth = plan.truth
        tracker = LedTracker(PARAMS)
        errors, identical = [], 0
        for i in range(len(truth)):
            frame = np.ascontiguousarray(renderer.color(i))
            frame = jpeg_round_trip(frame) if jpeg else frame
            det = detect_led(frame, PARAMS)
            tracked = tracker.detect(frame)
            identical += tracked == det
            if truth.led_visible.iat[i]:
                assert det.found and tracked.found
                errors.append(math.hypot(det.u - truth.led_u.iat[i], det.v - truth.led_v.iat[i]))
                errors.append(math.hypot(tracked.u - truth.led_u.iat[i], tracked.v - truth.led_v.iat[i]))
            else:
                assert not det.found and not tracked.found
        assert np.median(errors) <= (0.3 if jpeg else 0.2)
        assert np.max(errors) <= 1.0
        assert identical >= 0.95 * len(truth)
        assert tracker.tracked >= 0.7 * len(truth)
        assert tracker.full_searches >= len(truth) // PARAMS.full_search_every


def _path(i: int) -> tuple[float, float]:
    """A smooth LED path (up to ~9 px a frame, as recorded sessions move fastest)."""
    return 320.3 + 180.0 * math.sin(0.05 * i), 240.7 + 120.0 * math.sin(0.035 * i + 0.4)


def test_tracker_follows_the_led_and_searches_the_whole_frame_on_schedule() -> None:
    rng = np.random.default_rng(121)
    scenes = SceneRenderer(640, 480, 121)
    distractors = spaced_distractors(rng, 640, 480, 6, None)
    params = DetectParams(full_search_every=5)
    tracker = LedTracker(params)
    errors = []
    for i in range(40):
        uv = _path(i)
        det = tracker.detect(scenes.color(rng, uv, 2.5, [d for d in distractors if math.dist((d.u, d.v), uv) > 30]))
        assert det.found
        errors.append(math.hypot(det.u - uv[0], det.v - uv[1]))
    assert np.median(errors) <= 0.05 and np.max(errors) <= 0.1  # measured 0.024 / 0.046 px
    assert tracker.full_searches == 8 and tracker.tracked == 32  # every 5th frame, the first included
    # track_window_px 0: no tracking, every frame a full-frame search
    untracked = LedTracker(DetectParams(track_window_px=0))
    for _ in range(3):
        untracked.detect(scenes.color(rng, _path(0)))
    assert untracked.full_searches == 3 and untracked.tracked == 0


def test_tracker_finds_the_led_again_after_it_is_hidden_or_jumps_out_of_the_window() -> None:
    rng = np.random.default_rng(131)
    scenes = SceneRenderer(640, 480, 131)
    tracker = LedTracker(PARAMS)
    here, there, far = (120.4, 110.2), (520.6, 380.3), (300.2, 60.8)
    for uv in (here, here, here, None, None, there, there, far, far):
        det = tracker.detect(scenes.color(rng, uv, 2.0))
        if uv is None:
            assert not det.found
        else:
            assert det.found and math.hypot(det.u - uv[0], det.v - uv[1]) < 0.3
    # mono frames have no LED and end the track
    assert not tracker.detect(scenes.color(rng, here).max(axis=2)).found


def test_tracker_searches_where_the_fk_hint_puts_the_led_before_the_whole_frame() -> None:
    """With no LED in the frame before (the first frame, after it was hidden), a window around the hint
    (where FK puts the LED) is searched before the whole frame: the LED is found there, with the
    full-frame search's detection. As around the last LED, every 2nd row outside the hint's window is
    searched too, so a hint that misses still finds an LED two rows tall; a frame with none takes the
    full-frame search. The hint is asked for only when the last LED's window and rows find nothing."""
    rng = np.random.default_rng(161)
    scenes = SceneRenderer(640, 480, 161)
    here, there, far = (120.4, 110.2), (520.6, 380.3), (300.2, 60.8)
    asked: list[tuple[float, float] | None] = []

    def hint_at(uv: tuple[float, float] | None):
        def hint() -> tuple[float, float] | None:
            asked.append(uv)
            return uv

        return hint

    tracker = LedTracker(PARAMS)
    # (LED, hint): the hint ~25 px off (an uncalibrated arm); the LED hidden, back where the hint says, a
    # jump, hidden again, and back where a hint misses it by far
    plan = [(here, (140.0, 95.0)), (here, (140.0, 95.0)), (None, (330.0, 250.0)), (there, (500.0, 400.0))]
    plan += [(far, (320.0, 80.0)), (None, (330.0, 250.0)), (here, (600.0, 60.0))]
    counts = []
    for uv, hint_uv in plan:
        frame = scenes.color(rng, uv, 2.0)
        det = tracker.detect(frame, hint_at(hint_uv))
        assert det == detect_led(frame, PARAMS)
        if uv is not None:
            assert det.found and math.hypot(det.u - uv[0], det.v - uv[1]) < 0.3
        else:
            assert not det.found
        counts.append((tracker.full_searches, tracker.hinted))
    assert counts == [(0, 1), (0, 1), (1, 1), (1, 2), (1, 2), (2, 2), (2, 3)]  # (full-frame searches, hinted)
    assert asked == [plan[i][1] for i in (0, 2, 3, 5, 6)]
    # where the FK window itself counts: an LED small enough (0.8 px) for its core to sit on rows the sparse
    # pass skips is found in the hint's window at full resolution; with a hint that misses it (or none),
    # only the full-frame search finds it
    small_rng = np.random.default_rng(173)
    small_scenes = SceneRenderer(640, 480, 173)
    hidden, small = small_scenes.color(small_rng, None), small_scenes.color(small_rng, (400.3, 200.0), 0.8)
    full = detect_led(small, PARAMS)
    assert full.found
    for hint_uv, expected in (((420.0, 185.0), (1, 1)), ((100.0, 100.0), (2, 0)), (None, (2, 0))):
        lost = LedTracker(PARAMS)
        lost.detect(hidden)
        assert lost.detect(small, None if hint_uv is None else hint_at(hint_uv)) == full
        assert (lost.full_searches, lost.hinted) == expected, hint_uv
    # without hints the first frame and each after a hidden one take the full-frame search
    plain = LedTracker(PARAMS)
    for uv, _ in plan:
        plain.detect(scenes.color(rng, uv, 2.0))
    assert plain.full_searches == 5 and plain.hinted == 0


def test_tracker_weighs_a_light_outside_its_window_against_the_one_it_follows() -> None:
    """The tracker starts on a still light (a false LED seen alone); the moving LED then shows up far outside
    the window. It is still found in every frame, as the detection or its runner-up, so the cross-frame
    check can reject the still one (detect.cross_frame_checks), and the choice between the two is the
    full-frame search's."""
    rng = np.random.default_rng(141)
    scenes = SceneRenderer(640, 480, 141)
    still = (90.4, 420.6)
    tracker = LedTracker(PARAMS)
    first = tracker.detect(scenes.color(rng, still, 2.5))
    assert first.found and math.hypot(first.u - still[0], first.v - still[1]) < 0.3
    for i in range(20):
        uv = _path(i)
        frame = scenes.color(rng, uv, 2.5, more_leds=[still])
        det, full = tracker.detect(frame), detect_led(frame, PARAMS)
        reported = [(det.u, det.v), (det.alt_u, det.alt_v)]
        assert min(math.dist(p, uv) for p in reported) < 0.3, i
        assert min(math.dist(p, still) for p in reported) < 0.3, i
        assert math.dist((det.u, det.v), (full.u, full.v)) < 1e-9
    assert tracker.tracked >= 15


def test_tracker_results_depend_only_on_the_frames_in_order() -> None:
    rng = np.random.default_rng(151)
    scenes = SceneRenderer(424, 240, 151)
    frames = [scenes.color(rng, (60.0 + 9.0 * i, 120.3 + 2.0 * i), 2.0, jpeg=True) for i in range(24)]
    runs = []
    for _ in range(2):
        tracker = LedTracker(PARAMS)
        runs.append([tracker.detect(f) for f in frames])
    assert runs[0] == runs[1]


def _bright_pixels(rgb: np.ndarray, floor: int, row_step: int = 1) -> np.ndarray:
    """(u, v) [N, 2] of the pixels whose three channels are all >= ``floor``, row-major, every
    ``row_step``-th row: the detector's bright-byte pass (``_bright_bytes`` + ``_full_pixels``) as pixels, which
    should equal ``cv2.findNonZero(cv2.inRange(rgb, (floor,) * 3, (255,) * 3))``."""
    from pipeline.vision.detect import _bright_bytes, _full_pixels

    height, width = rgb.shape[:2]
    flat = rgb.reshape(height, width * 3)
    pixel = _full_pixels([_bright_bytes(flat[::row_step], floor, 0, 0, row_step, width)])
    return np.stack([pixel % width, pixel // width], axis=1).astype(np.int32)


@pytest.mark.parametrize("floor", [1, 90, 168, 255])
def test_bright_pixels_equal_opencvs_three_channel_in_range(floor: int) -> None:
    """The fast bright-pixel pass is exactly findNonZero(inRange(...)), order included, on noise with
    saturated spots, single bright channels and a non-contiguous view."""
    import cv2

    rng = np.random.default_rng(floor)
    frame = (rng.random((97, 131, 3)) ** 3 * 256).astype(np.uint8)
    frame[rng.random(frame.shape[:2]) < 0.02] = 255
    frame[10:14, 20:30, 0] = 255  # bright red only
    for image in (frame, frame[5:90, 3:120]):
        expected = cv2.findNonZero(cv2.inRange(image, (floor,) * 3, (255,) * 3))
        expected = np.empty((0, 2), np.int32) if expected is None else expected.reshape(-1, 2)
        got = _bright_pixels(image, floor)
        assert got.dtype == expected.dtype
        np.testing.assert_array_equal(got, expected)
    assert _bright_pixels(np.zeros((4, 4, 3), np.uint8), 10).shape == (0, 2)


def test_shortcuts_equal_the_plain_computations() -> None:
    """The detector's shortcuts give exactly what they replace: bright pixels of a frame large enough for
    the row-maximum pass (strided rows too) against inRange + findNonZero; a core mask's component
    statistics without labelling (one contour) against connectedComponentsWithStats, on masks with holes,
    islands in holes and border contact; the mirror-image column range against the per-index test."""
    import cv2

    from pipeline.vision.detect import _components, _mirror_span

    rng = np.random.default_rng(4)
    frame = (rng.random((480, 640, 3)) ** 8 * 256).astype(np.uint8)
    frame[rng.random(frame.shape[:2]) < 0.002] = 255
    for floor, step in ((114, 1), (114, 2), (30, 2)):
        image = frame[::step]
        expected = cv2.findNonZero(cv2.inRange(image, (floor,) * 3, (255,) * 3)).reshape(-1, 2)
        np.testing.assert_array_equal(_bright_pixels(frame, floor, step), expected * [1, step])  # frame rows

    for trial in range(3000):
        height, width = rng.integers(1, 24, 2)
        core = rng.random((height, width)) < rng.choice([0.1, 0.4, 0.8])
        if trial % 2:  # discs, rings (holes) and an island inside a ring
            rows, cols = np.ogrid[:height, :width]
            cy, cx, radius = rng.uniform(-2, height + 2), rng.uniform(-2, width + 2), rng.uniform(0.5, 8)
            distance = np.hypot(rows - cy, cols - cx)
            core = (distance <= radius) & ((distance >= radius - 1.5) | (distance <= radius / 4) | (trial % 4 == 1))
        if not core.any():
            continue
        cu, cv = (int(x) for x in rng.integers(-3, 30, 2))
        mask, stats, u, v = _components(core, (5, 7), cu + 5, cv + 7)
        _, labels, all_stats, centres = cv2.connectedComponentsWithStats(core.view(np.uint8), connectivity=8)
        # the nearest component holding its own centre pixel (a ring or a crescent only when all are)
        distance = np.hypot(centres[1:, 0] - cu, centres[1:, 1] - cv)
        solid = np.array(
            [
                0 <= round(x) < width and 0 <= round(y) < height and labels[round(y), round(x)] == k + 1
                for k, (x, y) in enumerate(centres[1:])
            ]
        )
        if len(solid) > 1 and solid.any():
            distance[~solid] = np.inf
        label = 1 + int(np.argmin(distance))
        assert stats == all_stats[label].tolist() and (u, v) == tuple(centres[label])
        np.testing.assert_array_equal(mask, labels == label)

    for centre in [*rng.uniform(-20, 40, 5000), *(k / 2 for k in range(-40, 80)), 7.0 + 1e-15, 6.5 - 1e-15]:
        for size in (1, 2, 7, 15, 23):
            inside = [i for i in range(size) if 0 <= 2.0 * centre - i <= size - 1]
            first, stop = _mirror_span(float(centre), size)
            assert list(range(first, stop)) == inside


def _points_within_every_pair(points: np.ndarray, radius: float) -> np.ndarray:
    """The reference: every pair compared (the computation before the grid)."""
    d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    return (d2 <= radius * radius).sum(axis=1)


@pytest.mark.parametrize("layout", ["empty", "one", "spread", "clusters", "on_the_grid"])
def test_neighbour_counts_equal_every_pair_compared(layout: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The static-site search's neighbour counts (a grid of radius-sized cells) are those of comparing every
    pair, also for points exactly one radius apart along the grid and for blocks split mid-cell."""
    from pipeline.vision import detect as detect_module

    rng = np.random.default_rng(7)
    radius = detect_module.STATIC_SITE_PX
    points = {
        "empty": np.empty((0, 2)),
        "one": np.array([[10.0, 20.0]]),
        "spread": rng.uniform(0, 640, (1500, 2)),
        "clusters": np.concatenate([rng.normal(c, 1.5, (300, 2)) for c in ((100, 100), (400, 300), (101, 103))]),
        "on_the_grid": np.array([[i * radius, j * radius] for i in range(-3, 4) for j in range(-3, 4)], float),
    }[layout]
    monkeypatch.setattr(detect_module, "PAIRS_PER_BLOCK", 997)  # many blocks, most ending inside a cell
    assert np.array_equal(detect_module._points_within(points, radius), _points_within_every_pair(points, radius))
