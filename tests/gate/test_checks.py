"""pipeline.gate.checks: the CONTRACT's status precedence, the seed's RMSE formula and the neighbour check,
against known cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.gate.checks import (
    NEIGHBOUR_FLOOR_M,
    NEIGHBOUR_FRAMES,
    assign_status,
    neighbour_allow_rmse_m,
    neighbour_rmse,
    rmse_m,
    status_detail,
)
from pipeline.io.tables import STATUSES


def test_status_follows_the_contract_precedence():
    # columns: led_found, depth_valid, joints_ok, x, rmse
    cases = [
        ((False, False, False, 2.0, np.nan), "led_not_found"),
        ((True, False, False, 2.0, np.nan), "depth_invalid"),
        ((True, True, False, 2.0, np.nan), "no_joint_state"),
        ((True, True, True, 2.0, 0.5), "x_out_of_range"),
        ((True, True, True, 0.5, 0.026), "rmse_above_gate"),
        ((True, True, True, 0.5, 0.025), "accepted"),
        ((True, True, True, 1.0, 0.001), "accepted"),
    ]
    cols = list(zip(*[c for c, _ in cases], strict=True))
    status = assign_status(
        np.array(cols[0]),
        np.array(cols[1]),
        np.array(cols[2]),
        np.array(cols[3]),
        np.array(cols[4]),
        x_range_m=1.0,
        allow_rmse_m=0.025,
    )
    assert status.tolist() == [s for _, s in cases]
    assert set(status) <= set(STATUSES)


def test_rmse_is_the_seed_formula():
    assert rmse_m(np.array([[0.0, 0, 0]]), np.array([[0.03, 0.0, 0.0]]))[0] == pytest.approx(0.03 / np.sqrt(3))


FRAME_NS = 33_333_333


def _smooth_residual(n: int, rng: np.random.Generator, noise_m: float = 0.0002) -> np.ndarray:
    """What the DH cannot model: a few mm that change smoothly (a step at each dwell ramps over frames),
    plus depth noise."""
    t = np.arange(n) / 30.0
    slow = np.stack([0.004 * np.sin(0.7 * t), 0.003 * np.cos(0.4 * t), 0.002 * t / t[-1]], axis=1)
    return slow + rng.normal(scale=noise_m, size=(n, 3))


def test_the_neighbour_check_finds_a_jump_off_a_smooth_residual_and_follows_a_linear_one():
    rng = np.random.default_rng(3)
    n = 300
    stamps = np.arange(n, dtype=np.int64) * FRAME_NS
    residual = _smooth_residual(n, rng)
    wrong = np.array([40, 41, 120, 250])  # two adjacent wrong detections too: the median of 8 holds
    direction = rng.normal(size=(len(wrong), 3))
    residual[wrong] += 0.005 * direction / np.linalg.norm(direction, axis=1, keepdims=True)  # 5 mm off
    deviation = neighbour_rmse(residual, stamps)
    right = np.setdiff1d(np.arange(n), wrong)
    assert np.all(np.isfinite(deviation))
    # 5 mm off is an RMSE of 2.89 mm against the right frames' noise (0.2 mm per axis)
    assert deviation[wrong].min() > 2.0e-3
    assert deviation[right].max() < 1.0e-3
    allow = neighbour_allow_rmse_m(deviation, 0.012)
    assert allow == NEIGHBOUR_FLOOR_M  # 5 sigma of 0.2 mm is below the floor
    assert set(np.flatnonzero(deviation > allow)) == set(wrong)
    ramp = np.outer(np.arange(n), [1e-4, -2e-4, 3e-4])  # a residual that changes linearly: no deviation
    assert np.nanmax(neighbour_rmse(ramp, stamps)[NEIGHBOUR_FRAMES:-NEIGHBOUR_FRAMES]) < 1e-12


def test_the_neighbour_check_skips_frames_without_a_residual_or_neighbours_and_never_looks_across_a_gap():
    n = 40
    stamps = np.arange(n, dtype=np.int64) * FRAME_NS
    stamps[20:] += 2_000_000_000  # a 2 s gap after frame 19
    residual = np.zeros((n, 3))
    residual[5] = np.nan  # no camera position
    residual[19] = 0.01  # the last frame before the gap, 10 mm off: judged by the frames before it only
    residual[20:] = 0.02  # a residual level after the gap that the frames before it must not see
    deviation = neighbour_rmse(residual, stamps)
    assert np.isnan(deviation[5])
    assert deviation[19] == pytest.approx(0.01)  # its neighbours (15-18) sit at 0
    assert deviation[18] == pytest.approx(0.0)  # the frame after the gap does not count
    assert deviation[20] == pytest.approx(0.0)  # nor the frames before it for the first one after
    lone = neighbour_rmse(np.zeros((2, 3)), stamps[:2])
    assert np.isnan(lone).all()  # fewer than two neighbours: not checked
    assert neighbour_allow_rmse_m(np.full(5, 0.01), 0.004) == 0.004  # never looser than the gate itself


def test_a_frame_off_its_neighbours_is_rmse_above_gate_with_its_own_detail():
    ones = np.ones(3, bool)
    rmse = np.array([0.001, 0.001, 0.030])
    off = np.array([False, True, False])
    status = assign_status(ones, ones, ones, np.zeros(3), rmse, x_range_m=1.0, allow_rmse_m=0.012, off_neighbours=off)
    assert status.tolist() == ["accepted", "rmse_above_gate", "rmse_above_gate"]
    detail = status_detail(
        status,
        led_detected=ones,
        depth_paired=ones,
        depth_valid_fraction=np.ones(3),
        joint_gap_s=np.zeros(3),
        rmse=rmse,
        off_neighbours=off,
    )
    assert detail.tolist() == [None, "off_neighbours", "above_allow_rmse"]
