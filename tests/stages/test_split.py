"""Stage split: trajectories and splits set on a copy, rows and order kept, splits only on accepted rows,
the same for the same input."""

from __future__ import annotations

import dataclasses

import pandas as pd
from frames import pandas_of

from pipeline.stages.ingest import ingest_stage
from pipeline.stages.recording import finish_recording
from pipeline.stages.split import split_stage


def test_split_sets_trajectories_and_splits_without_touching_anything_else(small_session, repo_params):
    robot = repo_params.load_robot()
    gated = pandas_of(finish_recording(ingest_stage(small_session, repo_params, robot), repo_params, robot).samples)
    before = gated.copy()
    out = pandas_of(split_stage(gated, repo_params.split))
    pd.testing.assert_frame_equal(gated, before)  # the input is not changed
    assert out["trajectory_id"].notna().all()
    assert set(out.loc[out["split"].notna(), "status"]) == {"accepted"}
    assert (out.loc[out["status"] == "accepted", "split"].notna()).all()
    rest = [c for c in out.columns if c not in ("trajectory_id", "split")]
    pd.testing.assert_frame_equal(out[rest], gated[rest])
    pd.testing.assert_frame_equal(pandas_of(split_stage(gated, repo_params.split)), out)
    # whole trajectories go to one split
    per_trajectory = out.dropna(subset=["split"]).groupby("trajectory_id")["split"].nunique()
    assert (per_trajectory == 1).all()


def test_splits_do_not_follow_the_labels_calibration(small_session, repo_params):
    """Workspace regions come from the nominal arm's FK of the joints, not from the labels: a batch's calibration
    changes when a recording is added, and with it every label, but no existing trajectory changes split. With
    the labels' own FK for regions, the same shift moves trajectories (the defect this guards against)."""
    import numpy as np

    from pipeline.io.tables import POSE_COLUMNS

    robot = repo_params.load_robot()
    gated = finish_recording(ingest_stage(small_session, repo_params, robot), repo_params, robot).samples
    params = dataclasses.replace(repo_params.split, stratify_voxel_m=0.02)  # small regions: a shift crosses them
    out = split_stage(gated, params, robot)
    moved_any = False
    for k, shift in enumerate((0.004, 0.011, 0.017)):
        relabelled = gated.copy()
        direction = np.array([1.0, -0.6, 0.4]) * (1 if k % 2 else -1)
        for c, d in zip(POSE_COLUMNS[:3], direction, strict=True):
            relabelled[c] = relabelled[c] + shift * d  # another calibration: every label moved
        again = split_stage(relabelled, params, robot)
        assert again["split"].tolist() == out["split"].tolist()
        by_labels = split_stage(relabelled, params)["split"].tolist()
        moved_any |= by_labels != split_stage(gated, params)["split"].tolist()
    assert moved_any  # the same shifts do move trajectories when regions follow the labels
