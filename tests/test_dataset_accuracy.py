"""The per-frame dataset against the simulator's truth, in every format.

The bounds are about twice what the product measures on these sessions (not issue 3's targets, which it beats
by 5-25x), so that a 2x regression fails. Measured 2026-12-16 on these tests' own sessions (the same
computations, printed): raw 640x480 LED pixel error median 0.023 px, p95 0.041 px; LED world position error median
0.105 mm, p95 0.32 mm; JPEG 424x240 pixel error median 0.016 px, p95 0.037 px; joints at the image stamp with
fine encoders p99 9.7e-5 rad, nearest-sample pairing 87x that; with 12-bit encoders p99 7.5e-4 rad (the
quantisation floor, half a step, is 7.7e-4, so that bound stays at 1e-3); every rejection reason found for every
truth frame (rates of 1.0, asserted >= 0.99).
"""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest
from frames import pandas_of

from pipeline.io.tables import STATUSES, to_table
from pipeline.params import load_params
from pipeline.run.recording import process_recording
from pipeline.simulate import SimConfig, simulate_session

FORMATS = {"mcap": ".mcap", "mcap-ros1": ".mcap", "bag": ".bag", "rosbag2": "", "rosbag2-mcap": ""}


@pytest.fixture(scope="module")
def params():
    return load_params("params.yaml")


@pytest.fixture(scope="module")
def robot(params):
    return params.load_robot()


def _simulate(tmp_path_factory, name: str, **kw):
    fmt = kw.get("fmt", "mcap")
    out = tmp_path_factory.mktemp(name) / f"{name}{FORMATS[fmt]}"
    res = simulate_session(out, SimConfig(**kw))
    return res.recording, pd.read_parquet(res.truth)


@pytest.fixture(scope="module")
def raw_session(tmp_path_factory):
    return _simulate(tmp_path_factory, "raw", duration_s=16.0, seed=11, width=640, height=480)


@pytest.fixture(scope="module")
def processed_raw(raw_session, params, robot):
    rec, truth = raw_session
    return pandas_of(process_recording(rec, params, robot).samples), truth


def _merge(samples: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    return samples.merge(truth, on="stamp_ns", suffixes=("", "_true"), validate="one_to_one")


def test_every_color_frame_has_exactly_one_row_with_one_status(processed_raw):
    samples, truth = processed_raw
    assert len(samples) == len(truth)
    assert samples["stamp_ns"].is_unique
    assert set(samples["stamp_ns"]) == set(truth["stamp_ns"])
    assert samples["status"].isin(STATUSES).all()
    to_table(samples, "samples")  # the schema holds


def test_led_pixel_is_within_a_twentieth_of_a_pixel_on_raw_frames(processed_raw):
    m = _merge(*processed_raw)
    seen = m[m["led_u"].notna() & m["led_u_true"].notna()]
    err = np.hypot(seen["led_u"] - seen["led_u_true"], seen["led_v"] - seen["led_v_true"])
    assert len(err) > 300
    assert np.median(err) <= 0.05
    assert np.percentile(err, 95) <= 0.09


def test_led_world_position_error_is_a_tenth_of_a_millimetre_median(processed_raw):
    m = _merge(*processed_raw)
    ok = m["depth_3D_x"].notna() & (m["expected_status"] != "depth_invalid") & m["led_world_x"].notna()
    d = (
        m.loc[ok, ["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy()
        - m.loc[ok, ["led_world_x", "led_world_y", "led_world_z"]].to_numpy()
    )
    err_mm = np.linalg.norm(d, axis=1) * 1000
    assert np.median(err_mm) <= 0.2
    assert np.percentile(err_mm, 95) <= 0.65


def _joint_errors(rec, truth, params, robot):
    """Per-frame max joint error of armpipe's interpolation and of nearest-sample pairing against the encoder
    signal at the image stamp, for frames where the arm moves fast (> 0.5 rad/s on some joint)."""
    from naive_pairing import nearest_joints

    from pipeline.stages import finish_recording, ingest_stage
    from pipeline.sync.stamps import order_by_stamp

    ing = ingest_stage(rec, params, robot)
    m = _merge(pandas_of(finish_recording(ing, params, robot).samples), truth)
    signal = m[[f"encoder_joint_{i}" for i in range(1, 7)]].to_numpy()
    speed = np.abs(np.gradient(signal, m["stamp_ns"].to_numpy() * 1e-9, axis=0)).max(axis=1)
    fast = (m["status"] != "no_joint_state").to_numpy() & (speed > 0.5)
    ours = m[[f"joint_{i}" for i in range(1, 7)]].to_numpy()
    order = order_by_stamp(ing.joints_stamp_ns).order
    near = nearest_joints(ing.joints_stamp_ns[order], ing.joints[order], m["stamp_ns"].to_numpy())
    return np.abs(ours - signal).max(axis=1)[fast], np.abs(near - signal).max(axis=1)[fast]


def test_joints_at_the_image_stamp_are_within_1e_3_rad_p99_with_12_bit_encoders(raw_session, params, robot):
    err, _ = _joint_errors(*raw_session, params, robot)
    assert len(err) > 50
    assert np.percentile(err, 99) <= 1e-3


def test_interpolation_is_what_makes_joints_right_nearest_pairing_is_40x_worse(tmp_path_factory, params, robot):
    # fine encoders, so that what is measured is the pairing method alone
    rec, truth = _simulate(
        tmp_path_factory, "fine", duration_s=10.0, seed=4, width=320, height=240, encoder_resolution_rad=1e-7
    )
    err, near_err = _joint_errors(rec, truth, params, robot)
    assert len(err) > 50
    assert np.percentile(err, 99) <= 2e-4
    assert np.percentile(near_err, 99) >= 40 * np.percentile(err, 99)


def test_each_rejection_reason_is_found_and_no_truth_rejected_frame_is_accepted(processed_raw):
    m = _merge(*processed_raw)
    # frames within measurement error of the RMSE or x gate (truth's near_gate) are ambiguous by nature
    m = m[~m["near_gate"]]
    for reason in STATUSES[:-1]:
        truth_rows = m["expected_status"] == reason
        if truth_rows.sum() == 0:
            continue
        hit = (m.loc[truth_rows, "status"] == reason).mean()
        assert hit >= 0.99, f"{reason}: only {hit:.3f} of {truth_rows.sum()} truth frames got it"
    assert not ((m["expected_status"] != "accepted") & (m["status"] == "accepted")).any()


def test_jpeg_frames_still_give_sub_pixel_led_positions(tmp_path_factory, params, robot):
    rec, truth = _simulate(
        tmp_path_factory, "jpeg", duration_s=8.0, seed=5, width=424, height=240, color_encoding="jpeg"
    )
    m = _merge(pandas_of(process_recording(rec, params, robot).samples), truth)
    seen = m[m["led_u"].notna() & m["led_u_true"].notna()]
    err = np.hypot(seen["led_u"] - seen["led_u_true"], seen["led_v"] - seen["led_v_true"])
    assert np.median(err) <= 0.035
    assert np.percentile(err, 95) <= 0.08


def _content_hash(df: pd.DataFrame) -> str:
    body = df.drop(columns=["recording"]).to_csv(index=False, float_format="%.12g")
    return hashlib.sha256(body.encode()).hexdigest()


def test_the_same_session_in_every_format_yields_identical_samples(tmp_path_factory, params, robot):
    hashes = {}
    for fmt in FORMATS:
        rec, _ = _simulate(
            tmp_path_factory, f"f_{fmt.replace('-', '_')}", duration_s=4.0, seed=3, width=320, height=240, fmt=fmt
        )
        hashes[fmt] = _content_hash(pandas_of(process_recording(rec, params, robot).samples))
    assert len(set(hashes.values())) == 1, hashes


def test_frames_beyond_the_x_range_get_x_out_of_range(tmp_path_factory, robot):
    from pipeline.params import params_from_dict

    rec, truth = _simulate(tmp_path_factory, "xr", duration_s=8.0, seed=8, width=320, height=240, x_range=0.25)
    params = params_from_dict({"gate": {"x_range": 0.25}}, base_dir=".")
    m = _merge(pandas_of(process_recording(rec, params, robot).samples), truth)
    m = m[~m["near_gate"]]
    truth_rows = m["expected_status"] == "x_out_of_range"
    assert truth_rows.sum() >= 20
    assert (m.loc[truth_rows, "status"] == "x_out_of_range").mean() >= 0.99
    assert not ((m["expected_status"] != "accepted") & (m["status"] == "accepted")).any()
