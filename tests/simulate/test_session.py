"""The simulator's sessions: their ground truth, and every recording format they are written in."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import ConfigError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import load_robot
from pipeline.geometry.transforms import apply_transform
from pipeline.readers import messages as rosmsg
from pipeline.readers import open_recording
from pipeline.simulate import FORMATS, SimConfig, simulate_session, truth_path_for
from pipeline.simulate.render import led_blob_centroid
from pipeline.simulate.session import FrameRenderer, plan_session

SUFFIX = {"mcap": ".mcap", "mcap-ros1": ".mcap", "bag": ".bag", "rosbag2": "", "rosbag2-mcap": ""}
SMALL = {"width": 424, "height": 240}
TOPICS = {
    "joints": "/left_arm/joint_states",
    "right": "/right_arm/joint_states",
    "color": "/camera/color/image_raw",
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "info": "/camera/color/camera_info",
    "online": "/camera/deprojection_position",
    "tf": "/tf_static",
}


def _read_all(path: Path) -> dict[str, list]:
    """Every message of a recording through pipeline.readers: topic -> [(log_time_ns, msgtype, msg)]."""
    out: dict[str, list] = {}
    with open_recording(path) as rec:
        for m in rec.messages():
            out.setdefault(m.topic, []).append((m.log_time_ns, m.msgtype, m.msg))
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A 4 s 424x240 rgb8 MCAP session with events, read back once."""
    out = tmp_path_factory.mktemp("sim") / "lab.mcap"
    result = simulate_session(out, SimConfig(duration_s=4.0, seed=3, **SMALL))
    return result, pd.read_parquet(result.truth), _read_all(result.recording)


def test_simulate_writes_the_recording_and_one_truth_row_per_color_frame(session) -> None:
    result, truth, msgs = session
    assert result.recording.exists() and result.truth == truth_path_for(result.recording)
    assert result.truth.name == "lab.truth.parquet"
    assert len(truth) == result.n_frames == len(msgs[TOPICS["color"]]) == 120
    stamps = [rosmsg.header_stamp_ns(m) for _, _, m in msgs[TOPICS["color"]]]
    assert sorted(stamps) == truth["stamp_ns"].tolist()
    assert set(truth["expected_status"]) <= {
        "led_not_found",
        "depth_invalid",
        "no_joint_state",
        "x_out_of_range",
        "rmse_above_gate",
        "accepted",
    }
    assert not [p for p in result.recording.parent.iterdir() if p.name.startswith(".")]  # no temp left


def test_messages_are_in_log_time_order_and_images_lag_their_stamps(session) -> None:
    _, _, msgs = session
    everything = sorted((t, topic) for topic, rows in msgs.items() for t, _, _ in rows)
    with open_recording(session[0].recording) as rec:
        logged = [m.log_time_ns for m in rec.messages()]
    assert logged == sorted(logged) and len(logged) == len(everything)
    for topic, lo, hi in (
        (TOPICS["color"], 0.030, 0.045),
        (TOPICS["depth"], 0.030, 0.045),
        (TOPICS["joints"], 0.001, 0.003),
    ):
        lag = np.array([(t - rosmsg.header_stamp_ns(m)) * 1e-9 for t, _, m in msgs[topic]])
        assert lag.min() >= lo - 1e-9 and lag.max() <= hi + 1e-9, topic
    # Joint messages sensed after an image are logged before it: log order differs from stamp order.
    stamp_order = sorted(
        (rosmsg.header_stamp_ns(m), topic) for topic in (TOPICS["color"], TOPICS["joints"]) for _, _, m in msgs[topic]
    )
    log_order = sorted(
        (t, topic, rosmsg.header_stamp_ns(m))
        for topic in (TOPICS["color"], TOPICS["joints"])
        for t, _, m in msgs[topic]
    )
    assert [s for _, _, s in log_order] != [s for s, _ in stamp_order]


def test_joint_states_carry_seven_names_in_one_shuffled_order_at_50_hz(session) -> None:
    _, _, msgs = session
    names = {tuple(m.name) for _, _, m in msgs[TOPICS["joints"]]}
    assert len(names) == 1
    (order,) = names
    assert sorted(order) == sorted([f"joint_{i}" for i in range(1, 7)] + ["gripper"])
    assert list(order) != sorted(order)
    stamps = np.array([rosmsg.header_stamp_ns(m) for _, _, m in msgs[TOPICS["joints"]]])
    period = np.median(np.diff(stamps)) * 1e-9
    assert abs(period - 0.02) < 0.001
    assert len(msgs[TOPICS["right"]]) > len(msgs[TOPICS["joints"]])  # the right arm has no gaps


def test_truth_pixel_is_the_rendered_blob_centroid_within_a_tenth_of_a_pixel(session) -> None:
    _, truth, msgs = session
    frames = {rosmsg.header_stamp_ns(m): (mt, m) for _, mt, m in msgs[TOPICS["color"]]}
    seen = truth[truth["led_visible"]]
    assert len(seen) > 80
    for row in seen.iloc[::7].itertuples():
        rgb = rosmsg.color_image(frames[row.stamp_ns][1], frames[row.stamp_ns][0])
        u, v = led_blob_centroid(rgb, (row.led_u, row.led_v))
        assert abs(u - row.led_u) < 0.1 and abs(v - row.led_v) < 0.1, row.frame_index
    for row in truth[~truth["led_visible"]].itertuples():  # hidden: nothing bright where it would be
        rgb = rosmsg.color_image(frames[row.stamp_ns][1], frames[row.stamp_ns][0])
        u, v = round(row.led_u), round(row.led_v)
        assert rgb[max(v - 10, 0) : v + 10, max(u - 10, 0) : u + 10].max() < 80


def test_true_depth_is_the_depth_image_at_the_led_and_holes_and_drops_match_events(session) -> None:
    _, truth, msgs = session
    depth = {rosmsg.header_stamp_ns(m): rosmsg.depth_image(m, mt) for _, mt, m in msgs[TOPICS["depth"]]}
    for row in truth.itertuples():
        if not row.depth_present:
            assert row.stamp_ns not in depth and row.event == "depth_dropped"
            assert row.expected_status in ("led_not_found", "depth_invalid")
            continue
        raw, scale = depth[row.stamp_ns]
        u, v = round(row.led_u), round(row.led_v)
        window = raw[v - 1 : v + 2, u - 1 : u + 2].astype(np.float64) * scale
        if row.depth_hole:
            assert np.all(window == 0.0) and row.expected_status == "depth_invalid"
        elif 2 <= u < 422 and 2 <= v < 238:
            assert abs(float(np.median(window)) - row.led_depth_m) < 0.002, row.frame_index
    assert (~truth["depth_present"]).sum() >= 1 and truth["depth_hole"].sum() >= 3


def test_deprojecting_the_true_pixel_with_camera_info_and_tf_static_gives_the_true_led(session) -> None:
    _, truth, msgs = session
    camera = rosmsg.camera_model(msgs[TOPICS["info"]][0][2])
    (tf,) = msgs[TOPICS["tf"]]
    edges = {(e.parent, e.child): e.child2parent for e in rosmsg.tf_edges(tf[2])}
    optical2world = edges[("world", "camera_link")] @ edges[("camera_link", "camera_color_optical_frame")]
    z = truth["led_depth_m"].to_numpy()
    ray = np.stack(
        [(truth["led_u"] - camera.cx) / camera.fx, (truth["led_v"] - camera.cy) / camera.fy, np.ones(len(z))], 1
    )
    world = apply_transform(optical2world, ray * z[:, None])
    expected = truth[["led_world_x", "led_world_y", "led_world_z"]].to_numpy()
    np.testing.assert_allclose(world, expected, atol=1e-9)
    assert (truth["led_depth_m"] > 0.25).all() and (truth["led_depth_m"] < 0.9).all()


def test_truth_joints_are_the_recorded_joint_states_interpolated_at_the_stamp(session) -> None:
    _, truth, msgs = session
    chain = [f"joint_{i}" for i in range(1, 7)]
    stamps = np.array([rosmsg.header_stamp_ns(m) for _, _, m in msgs[TOPICS["joints"]]])
    positions = np.array([rosmsg.joint_positions(m, chain) for _, _, m in msgs[TOPICS["joints"]]])
    order = np.argsort(stamps)
    stamps, positions = stamps[order], positions[order]
    ok = truth["joint_1"].notna()
    for j, name in enumerate(chain):
        t0 = stamps[0]  # interpolate on small integers: ns since epoch lose precision as float64
        expected = np.interp(
            (truth.loc[ok, "stamp_ns"] - t0).to_numpy(float), (stamps - t0).astype(float), positions[:, j]
        )
        np.testing.assert_allclose(truth.loc[ok, name], expected, atol=1e-12)
    robot = load_robot("robots/hex7bot_left.yaml")
    pose = forward_pose(robot, truth.loc[ok, chain].to_numpy())
    np.testing.assert_allclose(truth.loc[ok, "end_effector_x"], pose[:, 0])
    fk = truth.loc[ok, ["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy()
    led = truth.loc[ok, ["led_world_x", "led_world_y", "led_world_z"]].to_numpy()
    np.testing.assert_allclose(truth.loc[ok, "rmse"], np.sqrt(((fk - led) ** 2).sum(1) / 3))
    # The physical arm is not what the encoders say.
    assert (truth[[f"true_{c}" for c in chain]].to_numpy() != truth[chain].to_numpy()).any()


def test_frames_in_joint_gaps_have_no_joint_message_within_the_max_gap(session) -> None:
    _, truth, msgs = session
    stamps = np.sort([rosmsg.header_stamp_ns(m) for _, _, m in msgs[TOPICS["joints"]]])
    no_joint = truth["expected_status"] == "no_joint_state"
    assert no_joint.sum() >= 1
    for row in truth.itertuples():
        before = stamps[stamps <= row.stamp_ns]
        after = stamps[stamps >= row.stamp_ns]
        gap = max(row.stamp_ns - before[-1], after[0] - row.stamp_ns) * 1e-9
        assert gap == pytest.approx(row.joint_gap_s, abs=1e-12)
        if row.expected_status == "no_joint_state":
            assert gap > 0.1 and row.event == "joint_gap"
        elif row.expected_status in ("x_out_of_range", "rmse_above_gate", "accepted"):
            assert gap <= 0.1


def test_statuses_follow_events_in_contract_precedence(session) -> None:
    _, truth, _ = session
    by_event = truth.groupby(truth["event"].fillna("none"))["expected_status"].agg(set)
    assert by_event["led_hidden"] == {"led_not_found"}
    assert by_event["depth_hole"] == {"depth_invalid"}
    assert by_event["depth_dropped"] == {"depth_invalid"}
    assert by_event["none"] <= {"accepted", "rmse_above_gate"}
    rejected = truth["expected_status"] == "rmse_above_gate"
    assert (truth.loc[rejected, "rmse"] > 0.025).all() and (
        truth.loc[truth["expected_status"] == "accepted", "rmse"] <= 0.025
    ).all()
    assert set(truth["segment_kind"]) == {"dwell", "move"}


def test_online_deprojection_is_published_for_a_subset_with_centimetre_error(session) -> None:
    _, truth, msgs = session
    online = {rosmsg.header_stamp_ns(m): rosmsg.point_xyz(m) for _, _, m in msgs[TOPICS["online"]]}
    assert 0.2 * len(truth) < len(online) < 0.8 * len(truth)
    rows = truth.set_index("stamp_ns")
    err = []
    for stamp, (frame, xyz) in online.items():
        assert frame == "world"
        row = rows.loc[stamp]
        assert row["led_visible"] and row["depth_present"] and not row["depth_hole"]
        np.testing.assert_allclose(xyz, row[["online_x", "online_y", "online_z"]].to_numpy(float))
        err.append(np.linalg.norm(xyz - row[["led_world_x", "led_world_y", "led_world_z"]].to_numpy(float)))
    assert 0.001 < np.median(err) < 0.02


def test_rmse_between_nominal_fk_and_the_true_led_is_mostly_5_to_30_mm_with_some_above_the_gate() -> None:
    rmse = np.concatenate(
        [plan_session(SimConfig(duration_s=20.0, seed=seed, events=False, **SMALL)).truth["rmse"] for seed in range(3)]
    )
    inside = ((rmse >= 0.005) & (rmse <= 0.030)).mean()
    above = (rmse > 0.025).mean()
    assert inside > 0.9
    assert 0.02 < above < 0.5


def test_x_out_of_range_is_labelled_when_the_true_led_is_beyond_x_range() -> None:
    x_range = float(plan_session(SimConfig(duration_s=3.0, seed=4, **SMALL)).truth["led_world_x"].median())
    truth = plan_session(SimConfig(duration_s=3.0, seed=4, x_range=x_range, **SMALL)).truth
    beyond = truth["led_world_x"] > x_range
    assert beyond.any() and (~beyond).any()
    usable = truth["led_visible"] & truth["depth_present"] & ~truth["depth_hole"] & (truth["joint_gap_s"] <= 0.1)
    assert (truth.loc[beyond & usable, "expected_status"] == "x_out_of_range").all()
    assert "x_out_of_range" not in set(truth.loc[~beyond, "expected_status"])


def test_without_events_every_frame_sees_led_depth_and_joints() -> None:
    truth = plan_session(SimConfig(duration_s=3.0, seed=5, events=False, **SMALL)).truth
    assert truth["led_visible"].all() and truth["depth_present"].all() and not truth["depth_hole"].any()
    assert (truth["joint_gap_s"] <= 0.1).all()
    assert set(truth["expected_status"]) <= {"accepted", "rmse_above_gate"}


def test_the_same_seed_gives_the_same_bytes_and_another_seed_does_not(tmp_path) -> None:
    cfg = SimConfig(duration_s=1.5, seed=9, **SMALL)
    a = simulate_session(tmp_path / "a" / "s.mcap", cfg)
    b = simulate_session(tmp_path / "b" / "s.mcap", cfg)
    c = simulate_session(tmp_path / "c" / "s.mcap", SimConfig(duration_s=1.5, seed=10, **SMALL))
    assert a.recording.read_bytes() == b.recording.read_bytes()
    assert a.truth.read_bytes() == b.truth.read_bytes()
    assert a.recording.read_bytes() != c.recording.read_bytes()
    bag_a = simulate_session(tmp_path / "a" / "s.bag", SimConfig(duration_s=1.5, seed=9, fmt="bag", **SMALL))
    bag_b = simulate_session(tmp_path / "b" / "s.bag", SimConfig(duration_s=1.5, seed=9, fmt="bag", **SMALL))
    assert bag_a.recording.read_bytes() == bag_b.recording.read_bytes()
    dirs = [
        simulate_session(tmp_path / x / "r2", SimConfig(duration_s=1.0, seed=9, fmt="rosbag2", **SMALL)) for x in "ab"
    ]
    files = [{p.name: p.read_bytes() for p in d.recording.iterdir()} for d in dirs]
    assert files[0] == files[1] and set(files[0]) == {"metadata.yaml", "r2.db3"}


def _stream_digest(path: Path) -> list[tuple]:
    """A format-independent view of every message: topic, log time, stamp, frame and payload values."""
    rows = []
    with open_recording(path) as rec:
        for m in rec.messages():
            msg = m.msg
            stamp = rosmsg.header_stamp_ns(msg) if hasattr(msg, "header") else None
            if hasattr(msg, "data"):
                payload = bytes(np.asarray(msg.data, dtype=np.uint8))
            elif hasattr(msg, "position"):
                payload = (tuple(msg.name), tuple(np.asarray(msg.position)), tuple(np.asarray(msg.velocity)))
            elif hasattr(msg, "point"):
                payload = tuple(rosmsg.point_xyz(msg)[1])
            elif hasattr(msg, "transforms"):
                payload = tuple((e.parent, e.child, e.child2parent.round(12).tobytes()) for e in rosmsg.tf_edges(msg))
            else:
                payload = tuple(rosmsg.camera_model(msg).K.ravel())
            rows.append((m.topic, m.log_time_ns, stamp, payload))
    return rows


@pytest.mark.parametrize("color,depth", [("rgb8", "16UC1"), ("jpeg", "32FC1")])
def test_every_format_decodes_to_the_same_message_streams(tmp_path, color, depth) -> None:
    streams = {}
    for fmt in FORMATS:
        cfg = SimConfig(duration_s=1.5, seed=2, fmt=fmt, color_encoding=color, depth_encoding=depth, **SMALL)
        result = simulate_session(tmp_path / f"{fmt}{SUFFIX[fmt]}", cfg)
        streams[fmt] = _stream_digest(result.recording)
    reference = streams.pop("mcap")
    assert len(reference) > 200
    for fmt, stream in streams.items():
        assert stream == reference, fmt
    with open_recording(tmp_path / "mcap.mcap") as rec:
        types = {name: info.msgtype for name, info in rec.topics().items()}
    assert types[TOPICS["color"]] == ("sensor_msgs/msg/CompressedImage" if color == "jpeg" else "sensor_msgs/msg/Image")


def test_mcap_files_have_schemas_and_chunk_crcs(tmp_path) -> None:
    from mcap.reader import make_reader

    for fmt, profile, encoding in (("mcap", "ros2", "ros2msg"), ("mcap-ros1", "ros1", "ros1msg")):
        result = simulate_session(tmp_path / f"{fmt}.mcap", SimConfig(duration_s=1.0, seed=1, fmt=fmt, **SMALL))
        with open(result.recording, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert reader.get_header().profile == profile
            summary = reader.get_summary()
            assert {s.encoding for s in summary.schemas.values()} == {encoding}
            assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
            assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count


def test_jpeg_color_keeps_the_led_within_a_third_of_a_pixel(tmp_path) -> None:
    result = simulate_session(tmp_path / "j.mcap", SimConfig(duration_s=1.0, seed=6, color_encoding="jpeg", **SMALL))
    truth = pd.read_parquet(result.truth).set_index("stamp_ns")
    msgs = _read_all(result.recording)
    errors = []
    for _, mt, m in msgs[TOPICS["color"]]:
        row = truth.loc[rosmsg.header_stamp_ns(m)]
        assert mt == "sensor_msgs/msg/CompressedImage" and "jpeg" in m.format
        if row["led_visible"]:
            u, v = led_blob_centroid(rosmsg.color_image(m, mt), (row["led_u"], row["led_v"]))
            errors.append(np.hypot(u - row["led_u"], v - row["led_v"]))
    assert np.median(errors) < 0.3


def test_without_tf_static_the_recording_has_no_tf_topic(tmp_path) -> None:
    result = simulate_session(tmp_path / "n.mcap", SimConfig(duration_s=1.0, seed=1, write_tf_static=False, **SMALL))
    with open_recording(result.recording) as rec:
        assert TOPICS["tf"] not in rec.topics() and TOPICS["color"] in rec.topics()


def test_rosbag2_output_is_a_directory_that_is_replaced_atomically(tmp_path) -> None:
    out = tmp_path / "bag2"
    first = simulate_session(out, SimConfig(duration_s=1.0, seed=1, fmt="rosbag2", **SMALL))
    assert (out / "metadata.yaml").exists() and (out / "bag2.db3").exists()
    assert first.truth == tmp_path / "bag2.truth.parquet"
    simulate_session(out, SimConfig(duration_s=1.0, seed=2, fmt="rosbag2-mcap", **SMALL))
    assert sorted(p.name for p in out.iterdir()) == ["bag2.mcap", "metadata.yaml"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag2", "bag2.truth.parquet"]


def test_bad_outputs_and_options_raise_config_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"'\.mcap' file name"):
        simulate_session(tmp_path / "x.bag", SimConfig(duration_s=1.0, **SMALL))
    with pytest.raises(ConfigError, match="is a directory"):
        simulate_session(tmp_path / "x.mcap", SimConfig(duration_s=1.0, fmt="rosbag2", **SMALL))
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a rosbag2 directory"):
        simulate_session(tmp_path / "plain", SimConfig(duration_s=1.0, fmt="rosbag2", **SMALL))
    with pytest.raises(ConfigError, match=r"color_encoding.*fmt"):
        SimConfig(color_encoding="png", fmt="zip")


def test_cli_options_map_onto_the_config() -> None:
    cfg = SimConfig.from_cli_options(
        fmt="bag",
        duration=5,
        seed=4,
        width=424,
        height=240,
        color="jpeg",
        depth="32FC1",
        events=False,
        tf_static=False,
        depth_background="backdrop",
    )
    assert (cfg.fmt, cfg.duration_s, cfg.seed, cfg.color_encoding, cfg.depth_encoding) == (
        "bag",
        5.0,
        4,
        "jpeg",
        "32FC1",
    )
    assert not cfg.events and not cfg.write_tf_static and cfg.depth_background == "backdrop"
    assert SimConfig.from_cli_options(color="raw").color_encoding == "rgb8"


@pytest.mark.parametrize("background", ["wall", "backdrop"])
def test_simulate_command_writes_the_depth_background_it_is_given(tmp_path, background: str) -> None:
    """``armpipe simulate --depth-background``: the recording's depth frames are the simulator's own for that
    background, pixel for pixel, and look like it (a far wall at ~1.6 m, or no returns at all)."""
    import subprocess
    import sys

    out = tmp_path / f"{background}.mcap"
    args = ["--duration", "1", "--seed", "6", "--width", "160", "--height", "120", "--no-events"]
    res = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "-q", "simulate", str(out), *args, "--depth-background", background],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    plan = plan_session(
        SimConfig(duration_s=1.0, seed=6, width=160, height=120, events=False, depth_background=background)
    )
    renderer = FrameRenderer(plan)
    frames = _read_all(out)[TOPICS["depth"]]
    assert len(frames) == len(plan.frame_stamp_ns)
    for i, (_, msgtype, msg) in enumerate(frames[:3]):
        depth, scale = rosmsg.depth_image(msg, msgtype)
        expected_mm = np.clip(np.rint(renderer.depth(i) * 1000.0), 0, 65535).astype(np.uint16)
        assert np.array_equal(depth, expected_mm), i
        zero = float(np.mean(depth == 0))
        median_m = float(np.median(depth[depth > 0])) * scale
        if background == "wall":
            assert zero < 0.01 and abs(median_m - 1.6) < 0.05, (zero, median_m)
        else:
            assert zero > 0.9, zero  # only the arm near the LED returns depth


def test_frames_render_the_same_whatever_order_they_are_rendered_in() -> None:
    plan = plan_session(SimConfig(duration_s=1.0, seed=8, **SMALL))
    forward = [FrameRenderer(plan).color(i) for i in (0, 5)]
    renderer = FrameRenderer(plan)
    backward = [renderer.color(i) for i in (5, 0)][::-1]
    assert all(np.array_equal(a, b) for a, b in zip(forward, backward, strict=True))


def test_with_distortion_the_truth_pixel_undistorts_back_onto_the_true_led_ray() -> None:
    import cv2

    distortion = (0.08, -0.12, 0.001, -0.0008, 0.02)
    plan = plan_session(SimConfig(duration_s=1.0, seed=3, events=False, distortion=distortion, **SMALL))
    truth = plan.truth
    pixels = truth[["led_u", "led_v"]].to_numpy().reshape(-1, 1, 2)
    normalised = cv2.undistortPoints(pixels, plan.camera.K, np.array(distortion)).reshape(-1, 2)
    ray = np.hstack([normalised, np.ones((len(truth), 1))]) * truth[["led_depth_m"]].to_numpy()
    world = apply_transform(plan.camera.optical2world, ray)
    np.testing.assert_allclose(world, truth[["led_world_x", "led_world_y", "led_world_z"]].to_numpy(), atol=1e-5)
    undistorted = plan_session(SimConfig(duration_s=1.0, seed=3, events=False, **SMALL)).truth
    assert np.abs(undistorted["led_u"] - truth["led_u"]).max() > 0.5


# ---------------------------------------------------------------------------------------------- hard scenes

from pipeline.simulate.effects import SceneEffects  # noqa: E402


def test_clean_sessions_carry_neutral_effect_columns(session) -> None:
    _, truth, _ = session
    assert (truth["exposure_gain"] == 1.0).all() and (truth["blur_px"] == 0.0).all()
    assert truth["reflection_u"].isna().all() and not truth["reflection_visible"].any()
    assert (truth["occluded_fraction"] == 0.0).all()


@pytest.fixture(scope="module")
def hard_plan():
    return plan_session(SimConfig(duration_s=4.0, seed=3, width=320, height=240, effects=SceneEffects.hard()))


def test_hard_scene_frames_are_deterministic_and_independent_of_render_order(hard_plan) -> None:
    again = plan_session(SimConfig(duration_s=4.0, seed=3, width=320, height=240, effects=SceneEffects.hard()))
    pd.testing.assert_frame_equal(hard_plan.truth, again.truth)
    first, second = FrameRenderer(hard_plan), FrameRenderer(again)
    late = second.color(40).tobytes()
    assert first.color(40).tobytes() == late
    assert first.color(3).tobytes() == second.color(3).tobytes()
    assert first.color(40).tobytes() == late


def test_hard_scene_truth_describes_each_effect(hard_plan) -> None:
    truth = hard_plan.truth
    gain = truth["exposure_gain"].to_numpy()
    assert gain.min() >= 0.5 and gain.max() <= 1.5 and np.ptp(gain) > 0.3
    assert np.abs(np.diff(gain)).max() < 0.05  # smooth: an auto-exposure, not a flicker
    moving = truth["segment_kind"] == "move"
    assert truth.loc[moving, "blur_px"].max() > 0.5 and truth.loc[~moving, "blur_px"].median() < 0.05
    shown = truth["reflection_visible"]
    assert shown.any() and (shown & ~truth["led_visible"]).sum() >= 3  # also while the LED is hidden
    assert (truth.loc[shown, "reflection_v"] > truth.loc[shown, "led_v"] + 5).all()  # below the LED
    occluded = truth["occluded_fraction"] > 0
    assert occluded.sum() >= 5 and truth["led_visible"][occluded].all()
    assert truth.loc[occluded, "occluded_fraction"].between(0.1, 0.6).all()
    assert any(d.kind == "glint_on_red" for d in hard_plan.distractors)


def test_hard_scene_led_saturates_blooms_with_gain_and_the_reflection_does_not_saturate(hard_plan) -> None:
    truth, renderer = hard_plan.truth, FrameRenderer(hard_plan)
    shown = np.flatnonzero(truth["reflection_visible"] & truth["led_visible"])
    low, high = (
        shown[np.argmin(truth["exposure_gain"].to_numpy()[shown])],
        shown[np.argmax(truth["exposure_gain"].to_numpy()[shown])],
    )
    areas = []
    for i in (low, high):
        frame = renderer.color(int(i)).astype(int)
        u, v = round(truth["led_u"].iat[i]), round(truth["led_v"].iat[i])
        patch = frame[v - 8 : v + 9, u - 8 : u + 9]
        areas.append(int((patch.min(axis=2) >= 250).sum()))
        ru, rv = round(truth["reflection_u"].iat[i]), round(truth["reflection_v"].iat[i])
        assert frame[rv - 3 : rv + 4, ru - 3 : ru + 4].min(axis=2).max() < 250
    assert areas[0] >= 1 and areas[1] > areas[0]


def test_encoder_noise_reaches_the_reported_joints() -> None:
    clean = plan_session(SimConfig(duration_s=2.0, seed=4, width=320, height=240))
    noisy = plan_session(
        SimConfig(duration_s=2.0, seed=4, width=320, height=240, effects=SceneEffects(encoder_noise_rad=5e-4))
    )
    diff = noisy.joint_position - clean.joint_position
    assert 3e-4 < float(np.std(diff)) < 8e-4
    np.testing.assert_array_equal(noisy.joint_stamp_ns, clean.joint_stamp_ns)
