"""pipeline.exporters.lerobot: a run exported as a LeRobotDataset, loaded with LeRobot itself (offline); frames
compared with the recording read independently (mcap_ros2)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from armpipe_process import REPO, run_armpipe


@pytest.fixture(scope="module")
def lerobot_dataset_cls():
    """LeRobot's LeRobotDataset (installed by scripts/install_lerobot.sh, which setup.sh runs); offline."""
    from pipeline.exporters import ExportError
    from pipeline.exporters.lerobot import import_lerobot_dataset

    os.environ["HF_HUB_OFFLINE"] = "1"  # loading a local root must not need the hub
    try:
        return import_lerobot_dataset()
    except ExportError as err:
        if os.environ.get("CI"):
            pytest.fail(f"CI must have LeRobot: {err}")
        pytest.skip(str(err))


@pytest.fixture(scope="module")
def lerobot_export(run_dir: Path, lerobot_dataset_cls) -> Path:
    out = run_dir.parent / "lerobot" / "LR"
    res = run_armpipe("export", "lerobot", run_dir, out, "--params", REPO / "params.yaml", cwd=run_dir.parent)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"wrote {out}: ")
    assert res.stderr == ""  # no encoder chatter (FFmpeg's "moving the moov atom", SVT-AV1's configuration)
    return out


def _evenly_timed_runs(stamps: list[int], fps: int) -> list[list[int]]:
    """The test's own reading of "evenly spaced": frame k of a run is within half a frame of k / fps."""
    runs: list[list[int]] = []
    for t in stamps:
        if runs and abs((t - runs[-1][0]) - len(runs[-1]) * 1e9 / fps) <= 0.5e9 / fps:
            runs[-1].append(t)
        else:
            runs.append([t])
    return runs


def test_lerobot_export_loads_in_lerobot_with_the_runs_values_and_frames(
    lerobot_export, lerobot_dataset_cls, samples, recorded_frames
):
    ds = lerobot_dataset_cls("armpipe/LR", root=lerobot_export, video_backend="torchcodec")
    accepted = samples[samples["status"] == "accepted"].set_index("stamp_ns")
    assert ds.meta.info["codebase_version"] == "v3.0" and ds.fps == 30
    assert ds.meta.robot_type == "hex7bot"  # the robot model (robots/hex7bot_left.yaml's model), not the arm's name
    assert len(ds) == len(accepted) == ds.meta.total_frames
    # episodes are the trajectories' accepted runs, ordered train, val, test
    splits = {name: range(*map(int, r.split(":"))) for name, r in ds.meta.info["splits"].items()}
    errors, seen, episode_trajectories = [], [], {}
    for i in range(len(ds)):
        item = ds[i]
        stamp, frame_index, split_index = item["source"].tolist()
        row = accepted.loc[stamp]
        assert frame_index == row["frame_index"]
        assert ("train", "val", "test")[split_index] == row["split"]
        episode = int(item["episode_index"])
        assert episode in splits[row["split"]]
        episode_trajectories.setdefault(episode, set()).add(row["trajectory_id"])
        assert item["header_stamp_ns"].tolist() == [stamp, row["depth_stamp_ns"]]
        for key, cols in (
            ("observation.state", [f"joint_{j}" for j in range(1, 7)]),
            ("observation.ee_pose", [f"end_effector_{a}" for a in ("x", "y", "z", "roll", "pitch", "yaw")]),
            ("observation.led_position", ["depth_3D_x", "depth_3D_y", "depth_3D_z"]),
            ("observation.led_pixel", ["led_u", "led_v"]),
            ("gate", ["rmse", "led_confidence"]),
        ):
            assert np.array_equal(item[key].numpy(), row[cols].to_numpy(np.float32)), key
        image = item["observation.images.color"].permute(1, 2, 0).numpy() * 255.0
        assert image.shape == (240, 320, 3)
        errors.append(np.abs(image - recorded_frames[stamp]).mean())
        seen.append(stamp)
    assert sorted(seen) == sorted(accepted.index)
    assert all(len(t) == 1 for t in episode_trajectories.values())  # one trajectory per episode
    # AV1 (LeRobot's libsvtav1, crf 30) of dark noisy 320x240 frames: measured mean abs error 2.59 (0-255) at most
    assert max(errors) < 5.0
    # stats as LeRobot computed them, over the accepted joints
    joints = accepted[[f"joint_{j}" for j in range(1, 7)]].to_numpy(np.float32)
    stats = ds.meta.stats["observation.state"]
    assert np.allclose(stats["mean"], joints.mean(axis=0), atol=1e-5)
    assert np.array_equal(stats["min"], joints.min(axis=0)) and np.array_equal(stats["max"], joints.max(axis=0))
    assert int(np.ravel(stats["count"])[0]) == len(accepted)
    assert ds.meta.stats["observation.images.color"]["mean"].shape == (3, 1, 1)
    on_disk = json.loads((lerobot_export / "meta" / "stats.json").read_text())
    assert list(on_disk) == sorted(on_disk)  # in name order, so the file is the same from run to run


def test_lerobot_features_name_their_units(lerobot_export):
    features = json.loads((lerobot_export / "meta" / "info.json").read_text())["features"]
    assert features["observation.state"]["names"] == [f"joint_{j}_rad" for j in range(1, 7)]
    assert features["observation.ee_pose"]["names"] == ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"]
    assert features["observation.led_position"]["names"] == ["x_m", "y_m", "z_m"]
    assert features["observation.led_pixel"]["names"] == ["u_px", "v_px"]
    assert features["gate"]["names"] == ["rmse_m", "led_confidence"]
    assert features["header_stamp_ns"]["names"] == ["color_ns", "depth_ns"]


def test_lerobot_video_has_the_mode_of_every_other_output(lerobot_export, run_dir):
    want = (run_dir / "samples.parquet").stat().st_mode & 0o777  # what the run wrote under this umask
    modes = {p.relative_to(lerobot_export): p.stat().st_mode & 0o777 for p in lerobot_export.rglob("*") if p.is_file()}
    assert any(p.suffix == ".mp4" for p in modes)
    assert modes == dict.fromkeys(modes, want)


def test_lerobot_time_is_real_time_inside_each_episode(lerobot_export, lerobot_dataset_cls, samples):
    """LeRobot's timestamps (index / fps) are the header stamps within half a frame, episode by episode, and a
    delta_timestamps window of k frames back spans k frames of real time."""
    fps = 30
    deltas = [-2 / fps, -1 / fps, 0.0]
    window = {"header_stamp_ns": deltas, "observation.state": deltas}
    ds = lerobot_dataset_cls("armpipe/LR", root=lerobot_export, video_backend="torchcodec", delta_timestamps=window)
    accepted = samples[samples["status"] == "accepted"]
    first_stamp: dict[int, int] = {}
    windows = 0
    for i in range(len(ds)):
        item = ds[i]
        episode = int(item["episode_index"])
        stamps = item["header_stamp_ns"][:, 0].tolist()  # color stamps at t-2, t-1, t
        first_stamp.setdefault(episode, stamps[-1])
        real_s = (stamps[-1] - first_stamp[episode]) / 1e9
        assert abs(float(item["timestamp"]) - real_s) <= 0.5 / fps, (episode, int(item["frame_index"]))
        pad = item["header_stamp_ns_is_pad"].tolist()
        for k, (stamp, padded) in enumerate(zip(stamps, pad, strict=True)):
            if not padded:
                assert abs((stamps[-1] - stamp) / 1e9 - (2 - k) / fps) <= 0.5 / fps
        windows += not any(pad)
        state = item["observation.state"][-1].numpy()
        row = accepted[accepted["stamp_ns"] == stamps[-1]].iloc[0]
        assert np.array_equal(state, row[[f"joint_{j}" for j in range(1, 7)]].to_numpy(np.float32))
    assert windows > 10  # full windows exist
    # episodes are exactly the evenly timed runs of each trajectory's accepted frames, split by split
    expected = []
    for split in ("train", "val", "test"):
        part = accepted[accepted["split"] == split].sort_values("frame_index")
        traj = part["trajectory_id"].to_numpy(np.int64)
        for _, rows in part.groupby(np.cumsum(np.r_[False, traj[1:] != traj[:-1]])[: len(part)]):
            expected += _evenly_timed_runs(rows["stamp_ns"].tolist(), fps)
    assert ds.meta.total_episodes == len(expected) > 3  # rejected frames cut trajectories into episodes
    got = [[] for _ in range(ds.meta.total_episodes)]
    for i in range(len(ds)):
        got[int(ds.hf_dataset[i]["episode_index"])].append(int(ds.hf_dataset[i]["source"][0]))
    assert got == expected


def test_lerobot_export_by_recording_is_the_recordings_evenly_timed_runs(
    run_dir, lerobot_dataset_cls, samples, tmp_path
):
    from pipeline.exporters.lerobot import export_lerobot

    result = export_lerobot(run_dir, tmp_path / "by_recording", episodes="recording", search=[run_dir.parent])
    ds = lerobot_dataset_cls("armpipe/by_recording", root=result.root, video_backend="torchcodec")
    accepted = samples[samples["status"] == "accepted"].sort_values("frame_index")
    runs = _evenly_timed_runs(accepted["stamp_ns"].tolist(), 30)
    assert result.episodes == ds.meta.total_episodes == len(runs)
    assert len(ds) == len(accepted)
    stamps = [int(ds[i]["source"][0]) for i in range(len(ds))]
    assert stamps == [t for run in runs for t in run]  # frame order of the recording


def test_lerobot_export_refuses_an_existing_directory(run_dir, lerobot_export):
    res = run_armpipe("export", "lerobot", run_dir, lerobot_export, cwd=run_dir.parent)
    assert res.returncode == 2 and "exists" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_lerobot_export_of_two_recordings_has_an_episode_each(
    run_dir, two_recordings, lerobot_dataset_cls, samples, tmp_path
):
    from pipeline.exporters.lerobot import export_lerobot

    both = two_recordings
    result = export_lerobot(both, tmp_path / "two", episodes="recording", search=[run_dir.parent])
    ds = lerobot_dataset_cls("armpipe/two", root=result.root, video_backend="torchcodec")
    accepted = samples[samples["status"] == "accepted"].sort_values("frame_index")
    n, runs = len(accepted), len(_evenly_timed_runs(accepted["stamp_ns"].tolist(), 30))
    assert result.episodes == ds.meta.total_episodes == 2 * runs and len(ds) == 2 * n
    assert np.array_equal(ds[0]["observation.state"].numpy(), ds[n]["observation.state"].numpy())
    assert int(ds[n]["episode_index"]) == runs and int(ds[n]["frame_index"]) == 0  # Y's first episode
