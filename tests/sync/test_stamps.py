"""pipeline.sync.stamps: joints at the color frames' header stamps, against known truth."""

from __future__ import annotations

import numpy as np
import pytest
from naive_pairing import nearest_joints

from pipeline.sync.stamps import interpolate_joints, order_by_stamp

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # realistic epoch stamps: precision must survive int64 -> float


def _trajectory(t_s: np.ndarray) -> np.ndarray:
    """Six joints moving at up to ~1 rad/s, smooth."""
    w = np.array([1.0, 0.8, 1.2, 0.6, 0.9, 1.1])
    return 0.9 * np.sin(np.outer(t_s, w) + np.arange(6))


def test_interpolated_joints_are_within_1e_3_rad_at_p99_and_nearest_pairing_is_10x_worse():
    rng = np.random.default_rng(0)
    joint_t = np.arange(0, 20, 0.02) + rng.normal(0, 0.001, 1000)  # 50 Hz with jitter
    joint_t.sort()
    image_t = np.arange(0.05, 19.9, 1 / 30)
    image_t = image_t + rng.normal(0, 0.003, image_t.size)
    js = T0 + np.round(joint_t * NS).astype(np.int64)
    qs = T0 + np.round(image_t * NS).astype(np.int64)
    truth = _trajectory((qs - T0) / NS)
    interp, gap, ok = interpolate_joints(js, _trajectory((js - T0) / NS), qs, 0.1)
    assert ok.all()
    err = np.abs(interp - truth).max(axis=1)
    near_err = np.abs(nearest_joints(js, _trajectory((js - T0) / NS), qs) - truth).max(axis=1)
    assert np.percentile(err, 99) <= 1e-3
    assert np.percentile(near_err, 99) >= 10 * np.percentile(err, 99)
    assert np.all(gap <= 0.03)


def test_frames_farther_than_the_gap_from_samples_on_either_side_get_no_joints():
    js = T0 + np.array([0, 20, 40, 300, 320]) * 1_000_000  # a 260 ms gap between 40 and 300 ms
    pos = np.arange(5, dtype=float)[:, None].repeat(6, axis=1)
    qs = T0 + np.array([-5, 10, 40, 100, 250, 310, 330]) * 1_000_000
    out, gap, ok = interpolate_joints(js, pos, qs, 0.1)
    assert ok.tolist() == [False, True, True, False, False, True, False]
    assert np.isnan(out[~ok]).all()
    assert out[1, 0] == pytest.approx(0.5)
    assert out[2, 0] == 2.0 and gap[2] == 0.0
    assert gap[3] == pytest.approx(0.2)


def test_duplicate_zero_and_backward_stamps_are_counted_and_repaired():
    stamps = np.array([10, 20, 20, 15, 0, 30, 25], dtype=np.int64)
    order = order_by_stamp(stamps)
    assert stamps[order.order].tolist() == [10, 15, 20, 25, 30]
    assert order.duplicates == 1
    assert order.zero == 1
    assert order.backward == 3  # 20->15, 15->0, 30->25
    assert order.order[2] == 1  # the first-logged of the duplicates wins


def _noisy_session(seed: int, noise_rad: float = 5e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """50 Hz samples of the smooth trajectory with Gaussian encoder noise, 30 Hz image stamps and truth."""
    rng = np.random.default_rng(seed)
    joint_t = np.sort(np.arange(0, 20, 0.02) + rng.normal(0, 0.001, 1000))
    image_t = np.arange(0.2, 19.8, 1 / 30) + rng.normal(0, 0.003, 588)
    js = T0 + np.round(joint_t * NS).astype(np.int64)
    qs = T0 + np.round(image_t * NS).astype(np.int64)
    pos = _trajectory((js - T0) / NS) + rng.normal(0, noise_rad, (js.size, 6))
    return js, pos, qs, _trajectory((qs - T0) / NS)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_local_quadratic_beats_the_linear_noise_floor_with_0_5_mrad_encoder_noise(seed: int) -> None:
    """Measured p99 of the worst joint: local_quadratic 0.72-0.81 mrad, linear 1.27-1.36 mrad."""
    js, pos, qs, truth = _noisy_session(seed)
    errors = {}
    for method in ("linear", "local_quadratic"):
        out, _gap, ok = interpolate_joints(js, pos, qs, 0.1, method=method)
        assert ok.all()
        errors[method] = np.percentile(np.abs(out - truth).max(axis=1), 99)
    assert errors["local_quadratic"] <= 1e-3
    assert errors["linear"] >= 1.15e-3
    assert errors["local_quadratic"] <= 0.7 * errors["linear"]


def test_local_quadratic_falls_back_to_linear_at_gaps_and_keeps_the_gap_contract() -> None:
    js, pos, qs, _ = _noisy_session(3)
    gap_lo, gap_hi = T0 + 8 * NS, T0 + 8 * NS + 60_000_000  # a 60 ms hole: within max_gap, but a gap
    keep = (js < gap_lo) | (js > gap_hi)
    js, pos = js[keep], pos[keep]
    linear, gap_l, ok_l = interpolate_joints(js, pos, qs, 0.1)
    local, gap_q, ok_q = interpolate_joints(js, pos, qs, 0.1, method="local_quadratic")
    np.testing.assert_array_equal(ok_l, ok_q)
    np.testing.assert_array_equal(gap_l, gap_q)
    near_gap = (qs > gap_lo - 70_000_000) & (qs < gap_hi + 70_000_000)  # a +-100 ms window spans the hole
    far = (qs < gap_lo - 200_000_000) | (qs > gap_hi + 200_000_000)
    assert near_gap.sum() >= 4
    np.testing.assert_array_equal(local[near_gap], linear[near_gap])
    assert (local[far] != linear[far]).all(axis=1).mean() > 0.9
    # the first and last frames have too few samples on one side for the window: linear there too
    edge_q = np.array([js[1] + 1_000_000, js[-2] + 1_000_000])
    np.testing.assert_array_equal(
        interpolate_joints(js, pos, edge_q, 0.1, method="local_quadratic")[0],
        interpolate_joints(js, pos, edge_q, 0.1)[0],
    )


def test_local_quadratic_falls_back_at_a_kink_and_rejects_unknown_methods() -> None:
    t = np.arange(0, 2, 0.02)
    js = T0 + np.round(t * NS).astype(np.int64)
    ramp = np.where(t > 1.0, (t - 1.0) * 2.0, 0.0)  # a dwell, then a 2 rad/s move: a kink at 1 s
    pos = np.repeat(ramp[:, None], 6, axis=1) + np.random.default_rng(4).normal(0, 1e-5, (t.size, 6))
    qs = T0 + np.round(np.array([0.5, 1.005, 1.5]) * NS).astype(np.int64)
    linear, _, _ = interpolate_joints(js, pos, qs, 0.1)
    local, _, _ = interpolate_joints(js, pos, qs, 0.1, method="local_quadratic")
    assert local[1, 0] == linear[1, 0]  # at the kink: linear (a quadratic through it would be off)
    assert abs(local[1, 0] - 0.01) < 1e-3
    with pytest.raises(ValueError, match=r"sync\.method"):
        interpolate_joints(js, pos, qs, 0.1, method="cubic")
