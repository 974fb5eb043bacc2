"""pipeline.exporters: a run exported for Foxglove (read back with mcap, messages decoded) and as a LeRobotDataset
(loaded with LeRobot itself, offline); frames compared with the recording read independently (mcap_ros2)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
ARMPIPE = Path(sys.executable).with_name("armpipe")


def _armpipe(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(ARMPIPE), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s simulated session at 320x240, run end to end without training (cwd: its folder)."""
    work = tmp_path_factory.mktemp("export")
    res = _armpipe("simulate", "X.mcap", "--duration", 2, "--width", 320, "--height", 240, cwd=work)
    assert res.returncode == 0, res.stderr
    res = _armpipe("run", "X.mcap", "--params", REPO / "params.yaml", "--out", "RUN", "--skip-train", cwd=work)
    assert res.returncode == 0, res.stderr
    return work / "RUN"


@pytest.fixture(scope="module")
def samples(run_dir: Path) -> pd.DataFrame:
    return pd.read_parquet(run_dir / "samples.parquet").sort_values("frame_index").reset_index(drop=True)


@pytest.fixture(scope="module")
def recorded_frames(run_dir: Path) -> dict[int, np.ndarray]:
    """The recording's color images by header stamp, read with mcap_ros2 (not armpipe's readers)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(run_dir.parent / "X.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/camera/color/image_raw"]):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            image = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
            out[stamp] = image if msg.encoding == "rgb8" else image[:, :, ::-1]
    return out


# --- Foxglove ---------------------------------------------------------------------------------------------------


def _read_mcap(path: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log_time_ns, decoded message)]; protobuf through mcap-protobuf-support, JSON by hand."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    protobuf = DecoderFactory()
    out: dict[str, list[tuple[int, object]]] = defaultdict(list)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                decoded = json.loads(message.data)
            else:
                assert channel.message_encoding == "protobuf"
                decoded = protobuf.decoder_for("protobuf", schema)(message.data)
            out[channel.topic].append((message.log_time, decoded))
    return out


@pytest.fixture(scope="module")
def foxglove_raw(run_dir: Path) -> dict[str, list[tuple[int, object]]]:
    out = run_dir.parent / "fox" / "X.mcap"
    res = _armpipe(
        "export", "foxglove", run_dir, out, "--image", "raw", "--params", REPO / "params.yaml", cwd=run_dir.parent
    )
    assert res.returncode == 0, res.stderr
    assert "60 frames of X" in res.stdout
    return _read_mcap(out)


def test_foxglove_export_holds_every_frame_with_its_recorded_image(foxglove_raw, samples, recorded_frames):
    images = foxglove_raw["/camera/color/image"]
    assert [t for t, _ in images] == samples["stamp_ns"].tolist()  # every frame, stamped with its header stamp
    for t, img in images:
        assert (img.width, img.height, img.encoding) == (320, 240, "rgb8")
        assert img.frame_id == "camera_color_optical_frame"
        pixels = np.frombuffer(img.data, np.uint8).reshape(240, 320, 3)
        assert np.array_equal(pixels, recorded_frames[t])  # raw: lossless
    counts = {topic: len(v) for topic, v in foxglove_raw.items()}
    for topic in ("/camera/color/camera_info", "/camera/color/annotations", "/armpipe/points", "/armpipe/frame"):
        assert counts[topic] == len(samples)


def test_foxglove_schemas_are_the_foxglove_ones(run_dir):
    from mcap.reader import make_reader

    with open(run_dir.parent / "fox" / "X.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_topic = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert by_topic == {
        "/camera/color/image": "foxglove.RawImage",
        "/camera/color/camera_info": "foxglove.CameraCalibration",
        "/camera/color/annotations": "foxglove.ImageAnnotations",
        "/tf": "foxglove.FrameTransforms",
        "/armpipe/points": "foxglove.SceneUpdate",
        "/armpipe/frame": "armpipe.Frame",
    }


def test_foxglove_annotations_show_the_detection_the_fk_projection_and_the_status(foxglove_raw, samples, run_dir):
    summary = json.loads((run_dir / "qa" / "summary.json").read_text())
    cam = summary["recordings"]["X"]["camera"]
    k, optical2world = np.array(cam["K"]), np.array(cam["optical2world"])
    world2optical = np.linalg.inv(optical2world)
    gaps = []
    for (_, ann), (_, row) in zip(foxglove_raw["/camera/color/annotations"], samples.iterrows(), strict=True):
        detected = np.isfinite(row["led_u"])
        assert len(ann.circles) == int(detected)
        if detected:
            assert (ann.circles[0].position.x, ann.circles[0].position.y) == pytest.approx((row["led_u"], row["led_v"]))
        assert row["status"] in ann.texts[0].text and f"#{row['frame_index']}" in ann.texts[0].text
        if np.isfinite(row["end_effector_x"]):
            p = world2optical[:3, :3] @ row[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
            p += world2optical[:3, 3]
            uv = (k[0, 0] * p[0] / p[2] + k[0, 2], k[1, 1] * p[1] / p[2] + k[1, 2])
            cross = ann.points[0].points
            centre = ((cross[0].x + cross[1].x) / 2, (cross[0].y + cross[1].y) / 2)
            assert centre == pytest.approx(uv, abs=1e-6)
            if row["status"] == "accepted":
                gaps.append(np.hypot(uv[0] - row["led_u"], uv[1] - row["led_v"]))
        else:
            assert len(ann.points) == 0
    # accepted frames pass a 25 mm gate at ~0.4 m: FK and detection agree to within 10.25 px (measured max)
    assert len(gaps) > 20 and max(gaps) < 21.0


def test_foxglove_transforms_chain_the_arm_to_the_fk_position_and_place_the_camera(foxglove_raw, samples, run_dir):
    from scipy.spatial.transform import Rotation

    def matrix(tf) -> np.ndarray:
        out = np.eye(4)
        q = tf.rotation
        out[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        out[:3, 3] = [tf.translation.x, tf.translation.y, tf.translation.z]
        return out

    tf_messages = foxglove_raw["/tf"]
    static = {(t.parent_frame_id, t.child_frame_id): matrix(t) for t in tf_messages[0][1].transforms}
    cam = json.loads((run_dir / "qa" / "summary.json").read_text())["recordings"]["X"]["camera"]
    assert np.allclose(static[("world", "camera_color_optical_frame")], cam["optical2world"], atol=1e-9)
    with_joints = samples[np.isfinite(samples["joint_1"])]
    dynamic = tf_messages[1:]
    assert [t for t, _ in dynamic] == with_joints["stamp_ns"].tolist()
    for (_, msg), (_, row) in zip(dynamic, with_joints.iterrows(), strict=True):
        chain = static[("world", "arm_base")]
        names = [t.child_frame_id for t in msg.transforms]
        assert names == [*(f"arm_link_{i}" for i in range(1, 7)), "led_fk"]
        for t in msg.transforms:
            chain = chain @ matrix(t)
        fk = row[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
        assert np.allclose(chain[:3, 3], fk, atol=1e-9)


def test_foxglove_points_and_frame_records_carry_the_positions_status_and_rmse(foxglove_raw, samples):
    for (_, scene), (_, rec), (_, row) in zip(
        foxglove_raw["/armpipe/points"], foxglove_raw["/armpipe/frame"], samples.iterrows(), strict=True
    ):
        entities = {e.id: e for e in scene.entities}
        led = row[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy(float)
        spheres = entities["led_camera"].spheres
        if np.all(np.isfinite(led)):
            p = spheres[0].pose.position
            assert np.allclose([p.x, p.y, p.z], led)
        else:
            assert len(spheres) == 0
        fk = row[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
        assert len(entities["led_fk"].spheres) == int(np.all(np.isfinite(fk)))
        assert rec["status"] == row["status"] and rec["frame_index"] == row["frame_index"]
        assert rec["accepted"] == (row["status"] == "accepted")
        if np.isfinite(row["rmse"]):
            assert rec["rmse_m"] == pytest.approx(row["rmse"])
            assert rec["residual_x_m"] == pytest.approx(row["depth_3D_x"] - row["end_effector_x"])
        else:
            assert rec["rmse_m"] is None


def test_a_moved_recording_is_one_line_naming_it_and_exit_2(run_dir, tmp_path):
    moved = tmp_path / "elsewhere"
    shutil.copytree(run_dir, moved / "RUN")
    res = _armpipe("export", "foxglove", moved / "RUN", tmp_path / "o.mcap", cwd=tmp_path)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert "recording X is missing or was moved" in res.stderr and "X.mcap" in res.stderr
    assert "--recordings DIR" in res.stderr  # how to point at the new place (tested below)


def test_foxglove_jpeg_export_of_a_moved_recording_without_camera_entry(
    run_dir, foxglove_raw, recorded_frames, tmp_path
):
    from pipeline.exporters.foxglove import export_foxglove

    bare = tmp_path / "RUN"
    shutil.copytree(run_dir, bare)
    summary = json.loads((bare / "qa" / "summary.json").read_text())
    for entry in summary["recordings"].values():
        entry.pop("camera", None)
    (bare / "qa" / "summary.json").write_text(json.dumps(summary))
    result = export_foxglove(bare, tmp_path / "o.mcap", None, search=[run_dir.parent], image_format="jpeg")
    again = export_foxglove(bare, tmp_path / "o2.mcap", None, search=[run_dir.parent], image_format="jpeg")
    assert result.path.read_bytes() == again.path.read_bytes()  # deterministic, byte for byte
    assert result.frames == len(foxglove_raw["/camera/color/image"])
    got = _read_mcap(result.path)
    assert list(got["/camera/color/camera_info"][0][1].K) == list(foxglove_raw["/camera/color/camera_info"][0][1].K)
    errors = []
    for t, img in got["/camera/color/image/compressed"]:
        assert img.format == "jpeg"
        rgb = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        errors.append(np.abs(rgb.astype(int) - recorded_frames[t]).mean())
    assert max(errors) < 5.0  # quality 90 on dark, noisy frames: measured 2.42 mean abs error (0-255) at most
    (static,) = got["/tf"]  # no robot given: only the camera's transform, once
    (want,) = [t for t in foxglove_raw["/tf"][0][1].transforms if t.child_frame_id == "camera_color_optical_frame"]

    def pose(t) -> list[float]:
        r, x = t.rotation, t.translation
        return [x.x, x.y, x.z, r.x, r.y, r.z, r.w]

    # from the recording's /tf_static: the summary's entry, up to rounding
    assert np.allclose(pose(static[1].transforms[0]), pose(want), atol=1e-12)


# --- LeRobot ----------------------------------------------------------------------------------------------------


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
    res = _armpipe("export", "lerobot", run_dir, out, "--params", REPO / "params.yaml", cwd=run_dir.parent)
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
    res = _armpipe("export", "lerobot", run_dir, lerobot_export, cwd=run_dir.parent)
    assert res.returncode == 2 and "exists" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def _two_recordings(run_dir: Path, dest: Path) -> Path:
    """A copy of the run whose recording X also appears as Y (same file, same frames): a two-recording run."""
    shutil.copytree(run_dir, dest)
    samples = pd.read_parquet(dest / "samples.parquet")
    samples = pd.concat([samples, samples.assign(recording="Y")], ignore_index=True)
    samples.to_parquet(dest / "samples.parquet")
    summary = json.loads((dest / "qa" / "summary.json").read_text())
    summary["recordings"]["Y"] = summary["recordings"]["X"]
    (dest / "qa" / "summary.json").write_text(json.dumps(summary))
    return dest


def test_foxglove_refuses_recordings_that_overlap_in_time(run_dir, tmp_path):
    from pipeline.exporters import ExportError
    from pipeline.exporters.foxglove import export_foxglove

    both = _two_recordings(run_dir, tmp_path / "RUN")
    with pytest.raises(ExportError, match="recordings X and Y overlap in time; export one at a time with --recording"):
        export_foxglove(both, tmp_path / "o.mcap", None, search=[run_dir.parent])
    assert not (tmp_path / "o.mcap").exists()


def test_lerobot_export_of_two_recordings_has_an_episode_each(run_dir, lerobot_dataset_cls, samples, tmp_path):
    from pipeline.exporters.lerobot import export_lerobot

    both = _two_recordings(run_dir, tmp_path / "RUN")
    result = export_lerobot(both, tmp_path / "two", episodes="recording", search=[run_dir.parent])
    ds = lerobot_dataset_cls("armpipe/two", root=result.root, video_backend="torchcodec")
    accepted = samples[samples["status"] == "accepted"].sort_values("frame_index")
    n, runs = len(accepted), len(_evenly_timed_runs(accepted["stamp_ns"].tolist(), 30))
    assert result.episodes == ds.meta.total_episodes == 2 * runs and len(ds) == 2 * n
    assert np.array_equal(ds[0]["observation.state"].numpy(), ds[n]["observation.state"].numpy())
    assert int(ds[n]["episode_index"]) == runs and int(ds[n]["frame_index"]) == 0  # Y's first episode


def test_a_missing_export_library_is_one_error_naming_the_install_command(monkeypatch, tmp_path):
    from pipeline.exporters import ExportError
    from pipeline.exporters.foxglove import export_foxglove
    from pipeline.exporters.lerobot import import_lerobot_dataset

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove now raises ImportError
    with pytest.raises(ExportError, match=r"the Foxglove SDK is not installed .*pip install 'armpipe\[export\]'"):
        export_foxglove(tmp_path, tmp_path / "o.mcap", None)
    monkeypatch.setitem(sys.modules, "lerobot.datasets.lerobot_dataset", None)
    with pytest.raises(ExportError, match=r"LeRobot is not installed .*bash scripts/install_lerobot.sh"):
        import_lerobot_dataset()


def test_an_export_never_writes_over_a_recording_or_file_it_reads(run_dir, tmp_path):
    recording = run_dir.parent / "X.mcap"
    before = recording.read_bytes()
    (tmp_path / "link.mcap").symlink_to(recording)
    for out in (recording, tmp_path / "link.mcap", run_dir / "samples.parquet"):
        res = _armpipe("export", "foxglove", run_dir, out, cwd=tmp_path)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
        assert "is the input" in res.stderr and "never written" in res.stderr
    assert recording.read_bytes() == before
