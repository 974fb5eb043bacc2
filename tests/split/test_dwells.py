"""pipeline/split/dwells.py: one averaged sample per dwell, against the simulator's truth, and dwells.parquet.

Bounds are about twice the level measured on this module's session (24 s, 640x480, seed 11, Gaussian encoder
noise of 0.5 mrad before the 12-bit quantisation), measured 2026-12-25 with these tests' own computations:
camera-derived LED position of one accepted dwell frame vs the true LED, median 0.118 mm; the ok dwells'
averaged position vs the true LED averaged over the same frames, median 0.025 mm (4.6x closer); joints of one
frame vs the encoder signal, median 0.24 mrad; averaged, 0.083 mrad (2.8x closer). Over seeds 11-14
(bench/bench_dwells.py) the LED ratio is 1.5x to 4.6x (median 2.2x): this session is the best of the four, so
its bounds hold for it, not for any session.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, load_schema, to_table
from pipeline.params import DwellParams, load_params
from pipeline.run.recording import process_recording
from pipeline.simulate import SimConfig, simulate_session
from pipeline.simulate.effects import SceneEffects
from pipeline.split import dwells as dwells_module
from pipeline.split import trajectories
from pipeline.split.dwells import DWELL_STATUSES, write_dwells
from pipeline.stages.split import split_stage


# the tests read the rows as DataFrames: the functions' frames and arrays converted at this edge
def average_dwells(samples, split, params) -> pd.DataFrame:
    return dwells_module.average_dwells(samples, split, params).to_pandas()


def segment_trajectories(samples: pd.DataFrame, split) -> tuple[pd.Series, pd.Series]:
    ids, dwell = trajectories.segment_trajectories(samples, split)
    return pd.Series(ids, index=samples.index), pd.Series(dwell, index=samples.index)


TRUE_LED = ("led_world_x", "led_world_y", "led_world_z")
ENCODER = tuple(f"encoder_joint_{i}" for i in range(1, 7))


@pytest.fixture(scope="module")
def params():
    return load_params("params.yaml")


@pytest.fixture(scope="module")
def session(tmp_path_factory, params):
    out = tmp_path_factory.mktemp("dwells") / "dwelling.mcap"
    config = SimConfig(duration_s=24.0, seed=11, effects=SceneEffects(encoder_noise_rad=0.0005))
    res = simulate_session(out, config)
    samples = split_stage(process_recording(res.recording, params, params.load_robot()).samples, params.split)
    samples = samples.to_pandas()
    return samples, pd.read_parquet(res.truth)


@pytest.fixture(scope="module")
def dwells(session, params):
    return average_dwells(session[0], params.split, params.dwells)


def _dwell_frames(samples: pd.DataFrame, truth: pd.DataFrame, params) -> pd.DataFrame:
    """The accepted frames of dwell trajectories, with their truth."""
    _, dwell = segment_trajectories(samples, params.split)
    merged = samples.assign(dwell=dwell.to_numpy()).merge(truth, on="stamp_ns", suffixes=("", "_true"))
    return merged[(merged["status"] == "accepted") & merged["dwell"]]


def test_every_dwell_trajectory_has_one_row_and_the_ok_ones_most_of_the_sessions_dwells(session, dwells, params):
    samples, truth = session
    _, dwell = segment_trajectories(samples, params.split)
    ids = samples.loc[dwell.to_numpy(), "trajectory_id"].astype("int64")
    assert sorted(dwells["trajectory_id"]) == sorted(ids.unique())
    assert dwells["status"].isin(DWELL_STATUSES).all()
    ok = dwells[dwells["status"] == "ok"]
    assert len(ok) >= 4
    # the frames of a dwell are mostly the simulator's dwell segments' (measured 0.86: the simulator's moves
    # start and end slower than split.dwell_velocity_rad_s, which the segmentation counts as dwelling)
    merged = samples.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    in_ok = merged["trajectory_id"].isin(ok["trajectory_id"]) & (merged["status"] == "accepted")
    assert (merged.loc[in_ok, "segment_kind"] == "dwell").mean() >= 0.75
    # a dwell's split is its trajectory's, and frames_used <= frames_accepted <= frames
    splits = samples[samples["split"].notna()].groupby("trajectory_id")["split"].first()
    for row in ok.itertuples():
        assert row.split == splits[row.trajectory_id]
        assert row.frames_used <= row.frames_accepted <= row.frames
        assert row.frames_used >= params.dwells.min_frames and row.spread_m <= params.dwells.max_spread_m


def test_the_averaged_led_position_is_several_times_closer_to_the_truth_than_one_frame(session, dwells, params):
    frames = _dwell_frames(*session, params)
    one_frame = np.linalg.norm(frames[list(CAMERA_COLUMNS)].to_numpy() - frames[list(TRUE_LED)].to_numpy(), axis=1)
    ok = dwells[dwells["status"] == "ok"].set_index("trajectory_id")
    true_mean = frames.groupby(frames["trajectory_id"].astype("int64"))[list(TRUE_LED)].mean().loc[ok.index]
    averaged = np.linalg.norm(ok[list(CAMERA_COLUMNS)].to_numpy() - true_mean.to_numpy(), axis=1)
    assert np.median(averaged) <= 0.05e-3  # measured 0.025 mm
    assert np.median(one_frame) / np.median(averaged) >= 2.3  # measured 4.6x


def test_the_averaged_joints_are_closer_to_the_encoder_signal_than_one_frame(session, dwells, params):
    frames = _dwell_frames(*session, params)
    one_frame = np.abs(frames[list(JOINT_COLUMNS)].to_numpy() - frames[list(ENCODER)].to_numpy())
    ok = dwells[dwells["status"] == "ok"].set_index("trajectory_id")
    true_mean = frames.groupby(frames["trajectory_id"].astype("int64"))[list(ENCODER)].mean().loc[ok.index]
    averaged = np.abs(ok[list(JOINT_COLUMNS)].to_numpy() - true_mean.to_numpy())
    assert np.median(averaged) <= 0.17e-3  # measured 0.083 mrad
    assert np.median(one_frame) / np.median(averaged) >= 1.4  # measured 2.8x


def test_the_spread_is_the_frames_scatter_and_a_wrong_detection_is_left_out(session, params):
    samples = session[0].copy()
    dwells = average_dwells(samples, params.split, params.dwells)
    best = dwells[dwells["status"] == "ok"].sort_values("frames_used").iloc[-1]
    rows = samples.index[(samples["trajectory_id"] == best.trajectory_id) & (samples["status"] == "accepted")]
    # a detection 5 mm off, which the nominal gate's 25 mm lets through, is not averaged (the frame moved is the
    # one nearest the mean, so it was averaged before)
    camera = samples.loc[rows, list(CAMERA_COLUMNS)].to_numpy()
    nearest = rows[int(np.argmin(np.linalg.norm(camera - best[list(CAMERA_COLUMNS)].to_numpy(float), axis=1)))]
    samples.loc[nearest, "depth_3D_x"] += 0.005
    moved = average_dwells(samples, params.split, params.dwells).set_index("trajectory_id").loc[best.trajectory_id]
    assert moved["frames_used"] == best.frames_used - 1
    assert abs(moved["depth_3D_x"] - best.depth_3D_x) < 0.1e-3
    # without the cut it moves the mean by 5 mm / n and the spread far above the frames' scatter
    loose = average_dwells(samples, params.split, dataclasses.replace(params.dwells, outlier_sigmas=1e6))
    loose = loose.set_index("trajectory_id").loc[best.trajectory_id]
    assert loose["spread_m"] > 3 * best.spread_m


def test_statuses_follow_their_precedence(session, params):
    samples = session[0]
    strict = average_dwells(samples, params.split, DwellParams(max_spread_m=1e-9))
    assert set(strict["status"]) <= {"spread_above_gate", "too_few_frames"}
    assert (strict["status"] == "spread_above_gate").any()
    many = average_dwells(samples, params.split, DwellParams(min_frames=100000, max_spread_m=1e-9))
    assert (many["status"] == "too_few_frames").all()
    # a dwell with no accepted frame has counts and nulls, never NaN in a written file
    empty = many[many["frames_used"] == 0]
    assert len(empty) and empty[list(CAMERA_COLUMNS)].isna().all().all()


def test_dwells_parquet_describes_itself_to_pyarrow_alone(session, params, tmp_path):
    path = write_dwells(session[0], params.split, params.dwells, tmp_path)
    table = pq.read_table(path)
    schema = load_schema("dwells")
    assert table.schema.names == schema.names
    assert table.schema.metadata[b"armpipe.schema"] == b"dwells"
    for col in schema.columns:
        meta = table.schema.field(col.name).metadata
        assert meta[b"description"] == col.doc.encode()
        if col.type.startswith(("int", "float")):
            assert meta[b"unit"] == col.unit.encode(), col.name
    assert table.schema.field("spread_m").metadata[b"unit"] == b"m"
    status = table.column("status").to_pylist()
    used = np.array(table.column("frames_used").to_pylist())
    assert set(status) <= set(schema.statuses)
    # a dwell with fewer than two frames averaged has a null spread (not NaN); one with none, null means
    assert table.column("spread_m").null_count == int((used < 2).sum())
    assert table.column("depth_3D_x").null_count == int((used == 0).sum())
    for i, value in enumerate(table.column("depth_3D_x").to_pylist()):
        assert (value is None) == (used[i] == 0) and (value is None or np.isfinite(value))


def test_a_status_outside_the_schemas_own_values_is_refused(dwells):
    bad = dwells.copy()
    bad.loc[0, "status"] = "accepted"
    with pytest.raises(Exception, match=r"unknown status values \['accepted'\]"):
        to_table(bad, "dwells")


# --- training (dwells.train) and calibration (dwells.calibrate_weights) --------------------------------------


def test_dwells_train_puts_each_ok_dwells_average_in_place_of_its_frames(session, params, tmp_path):
    from pipeline.learning.inputs import load_training_inputs
    from pipeline.split.trajectories import write_dataset

    samples = session[0]
    write_dataset(samples, tmp_path)
    write_dwells(samples, params.split, params.dwells, tmp_path)
    on = params.replace(dwells=dataclasses.replace(params.dwells, train=True))
    frames = load_training_inputs(tmp_path / "splits", params, "fk").frame("train")
    averaged = load_training_inputs(tmp_path / "splits", on, "fk").frame("train")
    dwells = pd.read_parquet(tmp_path / "dwells.parquet")
    ok = dwells[(dwells["status"] == "ok") & (dwells["split"] == "train")]
    assert len(ok) >= 2
    replaced = frames["trajectory_id"].isin(ok["trajectory_id"])
    assert len(averaged) == len(frames) - int(replaced.sum()) + len(ok)
    rows = averaged[averaged["trajectory_id"].isin(ok["trajectory_id"])]
    assert len(rows) == len(ok) and (rows["status"] == "accepted").all()
    np.testing.assert_allclose(
        rows.sort_values("trajectory_id")[list(CAMERA_COLUMNS)].to_numpy(),
        ok.sort_values("trajectory_id")[list(CAMERA_COLUMNS)].to_numpy(),
    )
    # the test split is the evaluation's: never replaced
    test_frames = load_training_inputs(tmp_path / "splits", on, "fk").frame("test")
    pd.testing.assert_frame_equal(test_frames, load_training_inputs(tmp_path / "splits", params, "fk").frame("test"))
    (tmp_path / "dwells.parquet").unlink()
    with pytest.raises(Exception, match=r"dwells\.train is on but there is no dwells\.parquet beside the splits"):
        load_training_inputs(tmp_path / "splits", on, "fk")


def test_frame_weights_weigh_a_noisier_dwell_less_and_leave_other_frames_at_one(session, params):
    from pipeline.calibration.fit import USABLE_STATUSES
    from pipeline.split.dwells import WEIGHT_RANGE, frame_weights

    samples = session[0].copy()
    dwells = average_dwells(samples, params.split, params.dwells)
    ok = dwells[dwells["status"] == "ok"]
    noisy = int(ok["trajectory_id"].iloc[0])
    rows = samples.index[samples["trajectory_id"] == noisy]
    camera = samples.loc[rows, list(CAMERA_COLUMNS)]
    samples.loc[rows, list(CAMERA_COLUMNS)] = camera.mean() + 3.0 * (camera - camera.mean())  # 3x the scatter
    w = frame_weights(samples, params.split, params.dwells, USABLE_STATUSES)
    _, dwell = segment_trajectories(samples, params.split)
    assert (w[~dwell.to_numpy()] == 1.0).all()  # moving frames
    assert ((w >= WEIGHT_RANGE[0]) & (w <= WEIGHT_RANGE[1])).all()
    mine = w[samples.index.get_indexer(rows)]
    others = w[dwell.to_numpy() & ~samples["trajectory_id"].eq(noisy).to_numpy() & (w != 1.0)]
    assert np.median(mine[mine != 1.0]) < 0.5 * np.median(others)  # about a third
    off = frame_weights(samples, params.split, DwellParams(min_frames=100000), USABLE_STATUSES)
    assert (off == 1.0).all()  # no dwell with enough frames: nothing is weighed


def test_calibration_weights_of_one_change_nothing_and_others_are_used(robot_for_calibration):
    from calibration_synthetic import synthetic_session

    from pipeline.calibration.fit import CalibrateParams, calibrate, calibration_to_dict

    obs = synthetic_session(robot_for_calibration, seed=3, duration_s=10.0).observations
    fit = CalibrateParams(max_nfev=30)
    plain = calibration_to_dict(calibrate([obs], robot_for_calibration, fit))
    ones = dataclasses.replace(obs, weight=np.ones(len(obs.frame_stamp_ns)))
    same = calibration_to_dict(calibrate([ones], robot_for_calibration, fit))
    plain.pop("data_hash"), same.pop("data_hash")
    assert same == plain
    n = len(obs.frame_stamp_ns)
    halves = dataclasses.replace(obs, weight=np.r_[np.full(n // 2, 0.25), np.ones(n - n // 2)])
    other = calibration_to_dict(calibrate([halves], robot_for_calibration, fit))
    assert other["world_to_camera_link"] != plain["world_to_camera_link"]


@pytest.fixture(scope="module")
def robot_for_calibration(params):
    return params.load_robot()


def test_the_report_shows_each_recordings_dwells_and_says_when_it_has_none(session, dwells):
    from pipeline.report import build_report

    samples = session[0]
    html = build_report(samples, None, dwells=dwells)
    section = html[html.index('id="dwells"') : html.index('id="rmse"')]
    ok = dwells[dwells["status"] == "ok"]
    row = section[section.index("<td>dwelling</td>") :]
    cells = [re.sub(r"<[^>]*>", "", "<td" + c.split("</td>")[0]) for c in row.split("<td")[1:9]]
    assert cells[:5] == [
        "dwelling",
        str(len(dwells)),
        str(len(ok)),
        str(int((dwells["status"] == "too_few_frames").sum())),
        str(int((dwells["status"] == "spread_above_gate").sum())),
    ]
    assert f"{ok['spread_m'].median() * 1000:.3f}" in section
    assert "Dwells (dwells.parquet): not available" in build_report(samples, None)
