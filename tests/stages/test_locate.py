"""Stage locate: where the camera pose came from is said; it never falls back to params silently."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from frames import pandas_of

from pipeline.params import params_from_dict
from pipeline.stages.ingest import ingest_stage
from pipeline.stages.locate import locate_stage

ROOT = Path(__file__).resolve().parents[2]


def test_locate_says_when_the_camera_pose_came_from_params(no_tf_static, repo_params):
    params = repo_params
    ing = ingest_stage(no_tf_static, params, params.load_robot())
    located = pandas_of(locate_stage(ing, params.depth, params.camera, detect=params.detect))
    assert located.camera_source == "params"
    assert any("no /tf_static" in p for p in located.problems)
    explicit = params_from_dict({"camera": {"source": "params"}}, ROOT).camera
    quiet = pandas_of(locate_stage(ing, params.depth, explicit, detect=params.detect))
    assert quiet.camera_source == "params"
    assert not any("camera pose" in p for p in quiet.problems)
    assert np.array_equal(quiet.optical2world, located.optical2world)  # the same pose either way
    assert quiet.table["depth_3D_x"].equals(located.table["depth_3D_x"])
    assert located.table["depth_3D_x"].notna().sum() > 10
