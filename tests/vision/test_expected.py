"""The other arm's LED (issue 23 item 6): a second LED as bright and as blurred as the tracked one, passing
within tens of pixels of it, is never accepted for it (``armpipe simulate --second-led``; vision.expected).

Measured (bench/second_led.py, 12 s sessions, params.yaml, seeds 1-7): before the check, 96-230 accepted frames
per session were on the second LED; after it none, accepted pixel error at most 0.13 px (the same seeds without
a second LED: at most 0.114 px)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from frames import pandas_of

from pipeline.params import load_params
from pipeline.run.recording import process_recording
from pipeline.simulate import SimConfig, simulate_session
from pipeline.simulate.session import plan_session
from pipeline.vision.expected import expected_position_checks

CLEAN_MAX_ERR_PX = 0.114  # the clean scene's largest accepted pixel error (seeds 1-7, 12 s; seed 5: 0.114)


def test_the_second_led_passes_within_tens_of_pixels_and_is_in_the_truth() -> None:
    plan = plan_session(SimConfig.from_cli_options(duration=8.0, seed=1, second_led=True))
    truth = plan.truth
    both = truth["led_visible"] & truth["second_led_visible"]
    gap = np.hypot(truth["second_led_u"] - truth["led_u"], truth["second_led_v"] - truth["led_v"])[both]
    assert both.mean() > 0.8
    assert 14.9 <= gap.min() < 20.0 and gap.max() > 50.0
    clean = plan_session(SimConfig.from_cli_options(duration=2.0, seed=1)).truth
    assert clean["second_led_u"].isna().all() and not clean["second_led_visible"].any()


def _hinted_track(n: int = 300) -> tuple[np.ndarray, ...]:
    """A moving LED, its FK hint (off by a smooth 20-30 px) and a second light circling the LED at 15-40 px."""
    t = np.arange(n) / 30.0
    led = np.stack([320 + 120 * np.sin(0.7 * t), 240 + 80 * np.cos(0.5 * t)], axis=1)
    hint = led - np.stack([25 + 3 * np.sin(0.3 * t), -8 + 2 * np.cos(0.2 * t)], axis=1)
    radius = 27.5 - 12.5 * np.cos(2 * np.pi * t / 4.0)
    other = led + radius[:, None] * np.stack([np.cos(2 * t), np.sin(2 * t)], axis=1)
    return t, led, hint, other


def test_the_runner_up_is_taken_where_the_fk_hint_expects_the_led() -> None:
    t, led, hint, other = _hinted_track()
    swap = (np.arange(len(t)) // 20) % 2 == 1  # the detector's choice is the other light in every other stretch
    chosen = np.where(swap[:, None], other, led)
    runner = np.where(swap[:, None], led, other)
    hidden = np.arange(100, 106)  # this arm's LED hidden: the other light is the only candidate
    chosen[hidden], runner[hidden] = other[hidden], np.nan
    found = np.ones(len(t), dtype=bool)
    stamps = (t * 1e9).astype(np.int64)
    check = expected_position_checks(*chosen.T, found, *runner.T, *hint.T, stamps)
    expect_swap = swap.copy()
    expect_swap[hidden] = False
    assert np.array_equal(check.take_alt, expect_swap)
    assert np.array_equal(np.flatnonzero(check.off_expected), hidden)
    assert not check.ambiguous.any()


def test_without_a_second_light_nothing_changes() -> None:
    t, led, hint, _ = _hinted_track()
    nan = np.full(len(t), np.nan)
    check = expected_position_checks(*led.T, np.ones(len(t), bool), nan, nan, *hint.T, (t * 1e9).astype(np.int64))
    assert not (check.take_alt.any() or check.off_expected.any() or check.ambiguous.any() or check.checked.any())


def _run(tmp_path, seed: int) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    rec = tmp_path / f"second_{seed}.mcap"
    sim = simulate_session(rec, SimConfig.from_cli_options(duration=12.0, seed=seed, second_led=True))
    params = load_params(None)
    result = process_recording(rec, params, params.load_robot())
    return pandas_of(result.samples), pd.read_parquet(sim.truth), result.summary


def _on_second(samples: pd.DataFrame, truth: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    err = np.hypot(samples["led_u"] - truth["led_u"], samples["led_v"] - truth["led_v"]).to_numpy()
    return err, (samples["status"] == "accepted").to_numpy()


@pytest.mark.parametrize("seed", [1, 5])
def test_a_second_led_is_never_accepted_and_accepted_frames_stay_at_the_clean_level(tmp_path, seed: int) -> None:
    samples, truth, summary = _run(tmp_path, seed)
    err, accepted = _on_second(samples, truth)
    # measured (seeds 1, 5): 303, 293 of 360 accepted; before the check 210 and 267, of which 149 and 173 on the
    # other LED
    assert accepted.sum() > 250
    assert err[accepted].max() <= 2 * CLEAN_MAX_ERR_PX  # measured 0.10, 0.13 px
    assert summary.detection.second_light_swapped_frames > 50


def test_a_static_second_light_is_left_to_the_static_check() -> None:
    """A glint on a red object stays put: the check stays off (the static check's case), nothing changes."""
    t, led, hint, _ = _hinted_track()
    glint = np.tile([[100.0, 100.0]], (len(t), 1))
    stamps = (t * 1e9).astype(np.int64)
    check = expected_position_checks(*led.T, np.ones(len(t), bool), *glint.T, *hint.T, stamps)
    assert not (check.checked.any() or check.take_alt.any() or check.ambiguous.any() or check.off_expected.any())


def test_the_calibrated_choice_takes_the_one_light_near_the_expected_place() -> None:
    """calibrated_choice: one candidate within near_px is the LED; both: ambiguous; a candidate but none near:
    off expected; no expected place or no candidate: unchecked."""
    from pipeline.vision.expected import CALIBRATED_NEAR_PX, calibrated_choice, calibrated_near_px

    near = calibrated_near_px(640)
    assert near == CALIBRATED_NEAR_PX and calibrated_near_px(320) == CALIBRATED_NEAR_PX / 2
    nan = [np.nan, np.nan]
    exp = np.array([[100.0, 100.0]] * 7 + [nan])
    a = np.array([[101, 100], [130, 100], [103, 100], [150, 90], [104, 104], nan, nan, [100, 100]], dtype=float)
    b = np.array([[140, 100], [100, 102], [97, 100], nan, nan, [100.5, 99], nan, nan], dtype=float)
    choice = calibrated_choice(exp, a, b, near)
    assert choice.pick.tolist() == [0, 1, -1, -1, 0, 1, -1, -1]
    assert choice.ambiguous.tolist() == [False, False, True, False, False, False, False, False]
    assert choice.off_expected.tolist() == [False, False, False, True, False, False, False, False]
    assert choice.checked.tolist() == [True] * 6 + [False, False]
    # the threshold is the boundary: a light just inside is taken, just outside left
    step = np.array([[near, 0.0]])
    edge = calibrated_choice(exp[:1], exp[:1] + step - 0.01, exp[:1] + step + 0.01, near)
    assert edge.pick.tolist() == [0]
