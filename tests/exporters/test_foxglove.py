"""pipeline.exporters.foxglove: a run exported for Foxglove, read back with mcap (messages decoded); frames compared
with the recording read independently (mcap_ros2)."""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from armpipe_process import REPO, run_armpipe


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
    res = run_armpipe(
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


def test_foxglove_refuses_recordings_that_overlap_in_time(run_dir, two_recordings, tmp_path):
    from pipeline.exporters import ExportError
    from pipeline.exporters.foxglove import export_foxglove

    both = two_recordings
    with pytest.raises(ExportError, match="recordings X and Y overlap in time; export one at a time with --recording"):
        export_foxglove(both, tmp_path / "o.mcap", None, search=[run_dir.parent])
    assert not (tmp_path / "o.mcap").exists()
