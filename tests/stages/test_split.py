"""Stage split: trajectories and splits set on a copy, rows and order kept, splits only on accepted rows,
the same for the same input."""

from __future__ import annotations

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
