"""Stage locate: where the camera pose came from is said; it never falls back to params silently."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import params_from_dict
from pipeline.run.recording import process_recording

ROOT = Path(__file__).resolve().parents[1]


def test_locate_says_when_the_camera_pose_came_from_params(no_tf_static, repo_params):
    params = repo_params
    robot = params.load_robot()
    result = process_recording(no_tf_static, params, robot)
    assert result.summary.camera.source == "params"
    assert any("no /tf_static" in p for p in result.summary.problems)
    explicit = params.replace(camera=params_from_dict({"camera": {"source": "params"}}, ROOT).camera)
    quiet = process_recording(no_tf_static, explicit, robot)
    assert not any("camera pose" in p for p in quiet.summary.problems)
    assert quiet.samples["depth_3D_x"].equals(result.samples["depth_3D_x"])  # the same pose either way
