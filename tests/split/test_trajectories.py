"""Trajectories and splits: segmentation from joint speed and gaps, stable ids, stable balanced splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from frames import read_parquet

from pipeline.errors import DataError
from pipeline.geometry.robot import load_robot
from pipeline.io.tables import JOINT_COLUMNS
from pipeline.learning.synth import synth_dataset
from pipeline.params import params_from_dict
from pipeline.split import trajectories
from pipeline.split.trajectories import split_balance, stable_hash63, write_dataset, write_splits

ROOT = Path(__file__).resolve().parents[2]
FRAME_NS = 33_333_333


# the tests build their rows as DataFrames: the functions' arrays (in row order) as Series on those rows' index
def assign_trajectories(frame: pd.DataFrame, params) -> pd.Series:
    return pd.Series(trajectories.assign_trajectories(frame, params), index=frame.index, name="trajectory_id")


def assign_splits(frame: pd.DataFrame, params) -> pd.Series:
    return pd.Series(trajectories.assign_splits(frame, params), index=frame.index, name="split", dtype=object)


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROOT / "robots" / "hex7bot_left.yaml")


@pytest.fixture(scope="module")
def params():
    return params_from_dict({}, base_dir=ROOT).split


def recording_rows(robot, name: str, joints: np.ndarray, stamps_ns: np.ndarray, seed: int = 0) -> pd.DataFrame:
    """Schema-complete rows for one recording with the given joints and stamps (all accepted)."""
    frame = synth_dataset(robot, len(joints), np.random.default_rng(seed), recording=name)
    frame["stamp_ns"] = stamps_ns.astype(np.int64)
    frame["log_time_ns"] = stamps_ns.astype(np.int64)
    for i, c in enumerate(JOINT_COLUMNS):
        frame[c] = joints[:, i]
    return frame


def dwell_move_session(rng: np.random.Generator, plan: list[tuple[str, int]], start_ns: int = 0):
    """Joints and stamps for a plan of ("dwell" | "move" | "gap", frames); a gap skips that many frames."""
    q = rng.uniform(-0.5, 0.5, 6)
    joints, stamps, truth = [], [], []
    t = start_ns
    for k, (kind, n) in enumerate(plan):
        if kind == "gap":
            t += n * FRAME_NS
            continue
        velocity = rng.choice([-1.0, 1.0], 6) * rng.uniform(0.3, 0.6, 6) if kind == "move" else np.zeros(6)
        for _ in range(n):
            q = q + velocity * FRAME_NS * 1e-9
            joints.append(q + rng.normal(0, 2e-4, 6))
            stamps.append(t)
            truth.append(k)
            t += FRAME_NS
    return np.array(joints), np.array(stamps, dtype=np.int64), np.array(truth)


def many_trajectory_recording(robot, name: str, n_trajectories: int, rng: np.random.Generator) -> pd.DataFrame:
    """A recording of alternating dwells and moves of random lengths."""
    plan = [("dwell" if k % 2 == 0 else "move", int(rng.integers(10, 60))) for k in range(n_trajectories)]
    joints, stamps, _ = dwell_move_session(rng, plan)
    return recording_rows(robot, name, joints, stamps)


def with_trajectories_and_splits(frame: pd.DataFrame, params) -> pd.DataFrame:
    frame = frame.copy()
    frame["trajectory_id"] = assign_trajectories(frame, params)
    frame["split"] = assign_splits(frame, params)
    return frame


def test_trajectories_are_cut_at_dwell_move_changes_and_at_gaps(robot, params):
    rng = np.random.default_rng(1)
    plan = [("dwell", 30), ("move", 40), ("dwell", 30), ("gap", 60), ("dwell", 30), ("move", 25)]
    joints, stamps, truth = dwell_move_session(rng, plan)
    ids = assign_trajectories(recording_rows(robot, "rec", joints, stamps), params).to_numpy()
    assert len(np.unique(ids)) == 5  # the two dwells either side of the gap stay separate
    for k in np.unique(truth):
        # each planned segment is (nearly) one trajectory: the centred speed window blurs 2 frames per edge
        _, counts = np.unique(ids[truth == k], return_counts=True)
        assert counts.max() >= (truth == k).sum() - 4
    assert ids.dtype == np.int64 and (ids >= 0).all()


def test_runs_shorter_than_the_minimum_join_the_run_before(robot):
    rng = np.random.default_rng(2)
    joints, stamps, _ = dwell_move_session(rng, [("dwell", 30), ("move", 2), ("dwell", 30)])
    frame = recording_rows(robot, "rec", joints, stamps)
    short_kept = assign_trajectories(frame, params_from_dict({"split": {"min_trajectory_frames": 1}}, ROOT).split)
    absorbed = assign_trajectories(frame, params_from_dict({"split": {"min_trajectory_frames": 8}}, ROOT).split)
    assert short_kept.nunique() >= 3
    assert absorbed.nunique() == 1


def test_rows_without_joints_take_the_trajectory_before_them(robot, params):
    rng = np.random.default_rng(3)
    joints, stamps, _ = dwell_move_session(rng, [("dwell", 30), ("move", 30)])
    joints[[0, 1, 40, 41]] = np.nan
    ids = assign_trajectories(recording_rows(robot, "rec", joints, stamps), params).to_numpy()
    assert ids[0] == ids[1] == ids[2]
    assert ids[40] == ids[39] and ids[41] == ids[39]


def test_trajectory_ids_depend_only_on_their_own_recording(robot, params):
    rng = np.random.default_rng(4)
    a = many_trajectory_recording(robot, "a", 12, rng)
    b = many_trajectory_recording(robot, "b", 12, rng)
    ids_alone = assign_trajectories(a, params).to_numpy()
    both = pd.concat([b, a], ignore_index=True)
    ids_together = assign_trajectories(both, params).to_numpy()[len(b) :]
    np.testing.assert_array_equal(ids_alone, ids_together)
    # shuffled rows give the same id per row
    shuffled = a.sample(frac=1.0, random_state=0)
    np.testing.assert_array_equal(assign_trajectories(shuffled, params).sort_index().to_numpy(), ids_alone)


def test_splits_do_not_move_when_recordings_are_added(robot, params):
    rng = np.random.default_rng(5)
    first = pd.concat([many_trajectory_recording(robot, f"rec{i:02d}", 6, rng) for i in range(20)], ignore_index=True)
    before = with_trajectories_and_splits(first, params)
    added = pd.concat(
        [many_trajectory_recording(robot, f"new{i}", 6, rng) for i in range(2)] + [first], ignore_index=True
    )
    after = with_trajectories_and_splits(added, params).iloc[len(added) - len(first) :].reset_index(drop=True)
    key = ["recording", "trajectory_id"]
    b = before.groupby(key)["split"].first()
    a = after.groupby(key)["split"].first()
    assert len(b) >= 100
    assert (a.loc[b.index] == b).all()


def test_a_different_seed_gives_a_different_assignment(robot):
    rng = np.random.default_rng(6)
    frame = many_trajectory_recording(robot, "rec", 80, rng)
    one = with_trajectories_and_splits(frame, params_from_dict({"split": {"seed": 1}}, ROOT).split)
    two = with_trajectories_and_splits(frame, params_from_dict({"split": {"seed": 2}}, ROOT).split)
    assert (one["split"] != two["split"]).mean() > 0.1


def test_no_trajectory_is_in_two_splits_and_only_accepted_rows_get_one(robot, params):
    rng = np.random.default_rng(7)
    frame = pd.concat([many_trajectory_recording(robot, f"r{i}", 10, rng) for i in range(5)], ignore_index=True)
    frame.loc[frame.index % 7 == 0, "status"] = "rmse_above_gate"
    out = with_trajectories_and_splits(frame, params)
    assert out.loc[out["status"] != "accepted", "split"].isna().all()
    assert out.loc[out["status"] == "accepted", "split"].isin(["train", "val", "test"]).all()
    labelled = out[out["split"].notna()]
    assert (labelled.groupby(["recording", "trajectory_id"])["split"].nunique() == 1).all()
    assert split_balance(out)["trajectories_in_several_splits"] == 0


@pytest.mark.parametrize(("n_recordings", "per_recording", "tolerance"), [(1, 400, 0.015), (60, 8, 0.03)])
def test_frame_fractions_are_close_to_the_configured_fractions(robot, params, n_recordings, per_recording, tolerance):
    rng = np.random.default_rng(8)
    frame = pd.concat(
        [many_trajectory_recording(robot, f"r{i}", per_recording, rng) for i in range(n_recordings)],
        ignore_index=True,
    )
    out = with_trajectories_and_splits(frame, params)
    fractions = out["split"].value_counts(normalize=True)
    for name, target in {"train": 0.8, "val": 0.1, "test": 0.1}.items():
        assert abs(fractions[name] - target) < tolerance, (name, fractions.to_dict())


def test_each_recording_matches_the_fractions_within_about_a_trajectory(robot, params):
    rng = np.random.default_rng(9)
    frame = many_trajectory_recording(robot, "rec", 50, rng)
    out = with_trajectories_and_splits(frame, params)
    largest = out.groupby("trajectory_id").size().max() / len(out)
    fractions = out["split"].value_counts(normalize=True)
    for name, target in {"train": 0.8, "val": 0.1, "test": 0.1}.items():
        assert abs(fractions.get(name, 0.0) - target) <= 2 * largest


def test_split_balance_reports_counts_and_workspace_coverage(robot, params):
    rng = np.random.default_rng(10)
    frame = pd.concat([many_trajectory_recording(robot, f"r{i}", 20, rng) for i in range(3)], ignore_index=True)
    out = with_trajectories_and_splits(frame, params)
    report = split_balance(out)
    per = report["splits"]
    assert sum(per[s]["frames"] for s in per) == len(out)
    assert per["train"]["trajectories"] + per["val"]["trajectories"] + per["test"]["trajectories"] == (
        out.groupby(["recording", "trajectory_id"]).ngroups
    )
    xs = out.loc[out["split"] == "train", "end_effector_x"]
    assert per["train"]["x_range_m"] == [xs.min(), xs.max()]
    assert 0 < per["train"]["voxels_occupied"] <= report["voxels_occupied_all"]
    assert 0 < per["val"]["voxel_coverage"] <= 1.0
    assert report["accepted_without_split"] == 0


def test_write_splits_writes_three_schema_files_that_read_back(robot, params, tmp_path):
    rng = np.random.default_rng(11)
    out = with_trajectories_and_splits(many_trajectory_recording(robot, "rec", 30, rng), params)
    paths = write_splits(out, tmp_path / "splits")
    assert sorted(paths) == ["test", "train", "val"]
    total = 0
    for name, path in paths.items():
        back = read_parquet(path)
        assert (back["split"] == name).all()
        total += len(back)
    assert total == len(out)


def test_write_splits_needs_a_split_column(robot, tmp_path):
    frame = synth_dataset(robot, 5, np.random.default_rng(0)).drop(columns=["split"])
    with pytest.raises(DataError, match="split"):
        write_splits(frame, tmp_path)


def test_stable_hash_is_fixed_across_runs():
    # a pinned value: ids and assignments must not change between machines, runs or Python versions
    assert stable_hash63("trajectory", "rec", 0) == 6347083037436418732
    assert 0 <= stable_hash63("x") < 2**63
    assert stable_hash63("trajectory", "rec", 0) != stable_hash63("trajectory", "rec", 1)


def test_split_balance_counts_what_a_grouping_of_the_rows_counts(robot, params):
    """Shuffled rows of several recordings, some without a trajectory: each figure is the pandas groupby's."""
    rng = np.random.default_rng(13)
    frame = pd.concat([many_trajectory_recording(robot, f"r{i}", 8, rng) for i in range(4)], ignore_index=True)
    frame.loc[frame.index % 5 == 0, "status"] = "led_not_found"
    out = with_trajectories_and_splits(frame, params).sample(frac=1.0, random_state=1)
    out["trajectory_id"] = pd.array(out["trajectory_id"], dtype="Int64")
    out.loc[out.index[:3], "trajectory_id"] = pd.NA
    report = split_balance(out)
    for name in ("train", "val", "test"):
        part = out[out["split"] == name]
        assert report["splits"][name]["frames"] == len(part)
        assert report["splits"][name]["trajectories"] == part.groupby(["recording", "trajectory_id"]).ngroups
        assert report["splits"][name]["recordings"] == part["recording"].nunique()
        voxels = {tuple(v) for v in np.floor(part[["end_effector_x", "end_effector_y", "end_effector_z"]] / 0.05)
                  .astype(int).to_numpy().tolist()}  # fmt: skip
        assert report["splits"][name]["voxels_occupied"] == len(voxels)
    assert report["accepted_frames"] == int((out["status"] == "accepted").sum())
    assert report["trajectories_in_several_splits"] == 0
    # one trajectory's row moved to another split is caught
    broken = out.copy()
    row = broken.index[broken["split"] == "train"][5]
    same = (broken["recording"] == broken.at[row, "recording"]) & (
        broken["trajectory_id"] == broken.at[row, "trajectory_id"]
    )
    assert same.sum() > 1
    broken.at[row, "split"] = "test"
    assert split_balance(broken)["trajectories_in_several_splits"] == 1


def test_each_split_file_is_the_bytes_of_its_rows_of_the_datasets_table(robot, params, tmp_path):
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from pipeline.io.tables import write_table

    rng = np.random.default_rng(14)
    frame = pd.concat([many_trajectory_recording(robot, f"r{i}", 10, rng) for i in range(3)], ignore_index=True)
    frame.loc[frame.index % 4 == 0, "status"] = "rmse_above_gate"
    out = with_trajectories_and_splits(frame, params)
    write_dataset(out, tmp_path)
    table = pq.read_table(tmp_path / "samples.parquet")
    for name in ("train", "val", "test"):
        rows = write_table(table.filter(pc.equal(table["split"], name)), tmp_path / f"{name}_rows.parquet")
        assert (tmp_path / "splits" / f"{name}.parquet").read_bytes() == rows.read_bytes(), name
        assert len(read_parquet(rows)) == int((out["split"] == name).sum()) > 0


def test_a_recording_without_accepted_rows_gets_no_split_and_the_others_are_unchanged(robot, params):
    rng = np.random.default_rng(15)
    good = many_trajectory_recording(robot, "good", 12, rng)
    rejected = many_trajectory_recording(robot, "rejected", 6, rng)
    rejected["status"] = "led_not_found"
    both = assign_splits(pd.concat([rejected, good], ignore_index=True), params)
    assert both.iloc[: len(rejected)].isna().all()
    assert both.iloc[len(rejected) :].tolist() == assign_splits(good, params).tolist()
    assert assign_splits(rejected, params).isna().all()
