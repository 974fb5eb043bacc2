"""pipeline.learning.synth: synthetic rows are the samples schema, joints within the limits, the pose the nominal
FK of the clean joints (noise only on the joint readings), seeded, and split files of the sizes asked for."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import ConfigError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import load_robot
from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS, load_schema, to_table
from pipeline.learning.synth import synth_dataset, write_synth_splits

ROBOT = "robots/hex7bot_left.yaml"


def test_rows_are_the_schema_with_the_pose_the_fk_of_joints_within_the_limits():
    robot = load_robot(ROBOT)
    rows = synth_dataset(robot, 400, np.random.default_rng(1))
    assert list(rows.columns) == load_schema("samples").names
    to_table(rows, "samples")  # valid against the schema (raises otherwise)
    q = rows[list(JOINT_COLUMNS)].to_numpy()
    assert (q >= robot.lower).all() and (q <= robot.upper).all()
    assert np.allclose(rows[list(POSE_COLUMNS)].to_numpy(), forward_pose(robot, q), atol=0, rtol=0)
    assert np.array_equal(rows[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy(), rows[list(POSE_COLUMNS[:3])])
    assert (rows["status"] == "accepted").all() and rows["trajectory_id"].is_unique
    spread = q.max(axis=0) - q.min(axis=0)  # uniform over the limits: 400 draws reach near both ends
    assert (spread > 0.9 * (robot.upper - robot.lower)).all()


def test_joint_noise_is_on_the_readings_only_and_the_same_seed_gives_the_same_rows():
    robot = load_robot(ROBOT)
    clean = synth_dataset(robot, 2000, np.random.default_rng(2))
    noisy = synth_dataset(robot, 2000, np.random.default_rng(2), joint_noise_rad=0.01)
    noise = noisy[list(JOINT_COLUMNS)].to_numpy() - clean[list(JOINT_COLUMNS)].to_numpy()
    assert 0.009 < noise.std() < 0.011 and abs(noise.mean()) < 0.001
    # the pose of the clean joints
    assert np.array_equal(noisy[list(POSE_COLUMNS)].to_numpy(), clean[list(POSE_COLUMNS)].to_numpy())
    again = synth_dataset(robot, 2000, np.random.default_rng(2))
    pd.testing.assert_frame_equal(again, clean)
    with pytest.raises(ConfigError, match="joint noise must be >= 0 rad"):
        synth_dataset(robot, 5, np.random.default_rng(0), joint_noise_rad=-1.0)


def test_split_files_hold_exactly_the_sizes_asked_for(tmp_path):
    paths = write_synth_splits(tmp_path, load_robot(ROBOT), 30, 5, 7, seed=4)
    sizes = {name: len(pd.read_parquet(path)) for name, path in paths.items()}
    assert sizes == {"train": 30, "val": 5, "test": 7}
    assert set(pd.read_parquet(paths["val"])["split"]) == {"val"}
