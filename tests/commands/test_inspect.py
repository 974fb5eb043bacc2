"""inspect: counts agree with the real recorder's metadata.yaml; rates, spans and problems are right."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.writer import Writer as McapWriter
from recording_writers import (
    FORMATS,
    MESSAGE_JOINT_ORDER,
    TOPICS,
    Builder,
    Event,
    metadata_topics,
    recording_path,
    sample_stream,
    write_recording,
)

from pipeline.commands.inspect import format_inspect, inspect_recording
from pipeline.errors import RecordingError
from pipeline.params import params_from_dict

DEFAULT_ROBOT = Path(__file__).resolve().parents[2] / "robots" / "hex7bot_left.yaml"


def test_inspect_counts_equal_the_metadata_of_every_rosbag2_fixture(rosbag2_fixtures: list[Path]) -> None:
    for folder in rosbag2_fixtures:
        report = inspect_recording(folder)
        assert {t["name"]: (t["type"], t["count"]) for t in report["topics"]} == metadata_topics(folder), folder.name
        storage = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert report["format"] == f"rosbag2-{storage['storage_identifier']}"
        assert report["recording"] == folder.name
        assert not report["truncated"]
        assert all(not p.startswith(folder.name) for p in report["problems"])  # no damage; only missing lab topics
        json.dumps(report)


def test_topics_of_types_without_headers_are_timed_by_log_time(rosbag2_fixtures: list[Path]) -> None:
    folder = next(f for f in rosbag2_fixtures if "/topic" in metadata_topics(f))
    topic = next(t for t in inspect_recording(folder)["topics"] if t["name"] == "/topic")
    assert topic["first_stamp_ns"] is None and topic["last_stamp_ns"] is None
    assert topic["median_rate_hz"] == pytest.approx(2.0, rel=0.05)  # the ROS 2 talker publishes at 2 Hz
    empty = next(t for t in inspect_recording(folder)["topics"] if t["count"] == 0)
    assert empty["first_log_ns"] is None and empty["median_rate_hz"] is None


@pytest.mark.parametrize("fmt", FORMATS)
def test_inspect_reports_counts_rates_and_spans(fmt: str, sample_recordings, sample_events) -> None:
    report = inspect_recording(sample_recordings[fmt])
    assert report["format"] == fmt
    assert report["problems"] == []
    assert report["size_bytes"] > 0
    by_name = {t["name"]: t for t in report["topics"]}
    for topic, msgtype in TOPICS.values():
        events = [e for e in sample_events if e.topic == topic]
        got = by_name[topic]
        assert (got["type"], got["count"]) == (msgtype, len(events))
        assert (got["first_log_ns"], got["last_log_ns"]) == (events[0].log_time_ns, events[-1].log_time_ns)
        if "stamp" in events[0].fields:
            assert (got["first_stamp_ns"], got["last_stamp_ns"]) == (
                events[0].fields["stamp"],
                events[-1].fields["stamp"],
            )
        else:
            assert got["first_stamp_ns"] is None
    assert by_name[TOPICS["joint_states"][0]]["median_rate_hz"] == pytest.approx(100.0)
    assert by_name[TOPICS["color"][0]]["median_rate_hz"] == pytest.approx(30.0, rel=1e-3)
    assert by_name[TOPICS["tf_static"][0]]["median_rate_hz"] is None
    json.dumps(report)


def test_format_inspect_prints_one_row_per_topic_and_the_problems(sample_recordings, tmp_path: Path) -> None:
    text = format_inspect(inspect_recording(sample_recordings["ros1-bag"]))
    assert "no problems found" in text
    for topic, msgtype in TOPICS.values():
        assert any(topic in line and msgtype in line for line in text.splitlines())
    only_joints = [e for e in sample_stream() if e.topic == TOPICS["joint_states"][0]]
    text = format_inspect(inspect_recording(write_recording(only_joints, tmp_path / "j.mcap", "mcap-ros2")))
    assert "problems:" in text and "missing required topic /camera/color/image_raw (color)" in text


def test_missing_expected_topics_are_problems_and_optional_ones_notes(tmp_path: Path) -> None:
    only_joints = [e for e in sample_stream() if e.topic == TOPICS["joint_states"][0]]
    report = inspect_recording(write_recording(only_joints, tmp_path / "joints.bag", "ros1-bag"))
    problems = report["problems"]
    for role in ("color", "depth", "camera_info"):
        assert f"missing required topic {TOPICS[role][0]} ({role})" in problems
    assert not any("joint_states" in p for p in problems)
    assert any(p.startswith("note: optional topic /tf_static (tf_static)") for p in problems)
    assert any(p.startswith("note: optional topic /camera/deprojection_position") for p in problems)


def test_expected_topics_come_from_the_params(sample_recordings) -> None:
    params = params_from_dict({"topics": {"color": "/other/color"}})
    problems = inspect_recording(sample_recordings["mcap-ros2"], params)["problems"]
    assert problems == ["missing required topic /other/color (color)"]


def test_a_topic_of_the_wrong_type_is_a_problem(tmp_path: Path) -> None:
    events = [
        replace(e, topic=TOPICS["color"][0]) if e.topic == TOPICS["deprojected"][0] else e
        for e in sample_stream()
        if e.topic != TOPICS["color"][0]
    ]
    problems = inspect_recording(write_recording(events, tmp_path / "w.mcap", "mcap-ros2"))["problems"]
    assert any("(color) has type geometry_msgs/msg/PointStamped" in p for p in problems)


def _retimed(events: list[Event], topic: str, stamps: dict[int, int]) -> list[Event]:
    """Events with the header stamps of ``topic``'s messages number i replaced by ``stamps[i]``."""
    out, index = [], 0
    for e in events:
        if e.topic == topic:
            if index in stamps:
                e = replace(e, fields={**e.fields, "stamp": stamps[index]})
            index += 1
        out.append(e)
    return out


def test_zero_and_backward_stamps_and_gaps_are_reported(tmp_path: Path) -> None:
    events = sample_stream(duration_s=2.0)
    joints, color = TOPICS["joint_states"][0], TOPICS["color"][0]
    joint_stamps = [e.fields["stamp"] for e in events if e.topic == joints]
    events = _retimed(events, joints, {10: 0, 11: 0, 50: joint_stamps[40]})
    events = [e for i, e in enumerate(events) if not (e.topic == color and 20 <= _index(events, i) < 40)]
    problems = inspect_recording(write_recording(events, tmp_path / "t.mcap", "mcap-ros2"))["problems"]
    assert f"topic {joints}: 2 of 200 messages have a zero header stamp" in problems
    assert any(
        p.startswith(f"topic {joints}: header stamp goes backwards 1 times (largest step back 0.090 s)")
        for p in problems
    )
    gap = [p for p in problems if p.startswith(f"topic {color}: 1 gaps longer than 5x the median period of 33.3 ms")]
    assert len(gap) == 1 and "longest 0.70 s" in gap[0]
    assert not any(p.startswith(f"topic {TOPICS['depth'][0]}") for p in problems)


def _index(events: list[Event], position: int) -> int:
    """Which message of its topic ``events[position]`` is."""
    topic = events[position].topic
    return sum(e.topic == topic for e in events[:position])


def test_truncation_is_reported_and_the_readable_part_inspected(tmp_path: Path, sample_recordings) -> None:
    data = sample_recordings["mcap-ros1"].read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: len(data) // 2])
    report = inspect_recording(path)
    assert report["truncated"]
    assert any("truncated" in p and "the rest is lost" in p for p in report["problems"])
    assert 0 < sum(t["count"] for t in report["topics"]) < 251
    assert "TRUNCATED" in format_inspect(report)


def _mcap_with(path: Path, channels: dict[str, tuple[str, str, bytes]], messages: list[tuple[str, int, bytes]]) -> Path:
    """An MCAP of hand-made channels: topic -> (schema name, schema encoding, schema text)."""
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2")
        ids = {}
        for topic, (name, encoding, text) in channels.items():
            ids[topic] = writer.register_channel(topic, "cdr", writer.register_schema(name, encoding, text))
        for topic, log_time, data in messages:
            writer.add_message(ids[topic], log_time, data, log_time)
        writer.finish()
    return path


def test_unknown_types_are_counted_without_decoding(tmp_path: Path) -> None:
    path = _mcap_with(
        tmp_path / "custom.mcap",
        {"/thing": ("custom_msgs/msg/Thing", "", b"")},
        [("/thing", i * 100_000_000, b"not cdr at all") for i in range(5)],
    )
    (topic,) = inspect_recording(path)["topics"]
    assert (topic["type"], topic["count"], topic["first_stamp_ns"]) == ("custom_msgs/msg/Thing", 5, None)
    assert topic["median_rate_hz"] == pytest.approx(10.0)


def test_messages_that_fail_to_decode_are_counted_and_reported(tmp_path: Path) -> None:
    builder = Builder(ros1=False)
    joints = [e for e in sample_stream(duration_s=0.1) if e.topic == TOPICS["joint_states"][0]]
    text = builder.store.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)[0].encode()
    messages = [(e.topic, e.log_time_ns, builder.serialize(e)) for e in joints]
    messages[3] = (messages[3][0], messages[3][1], b"\x00\x01\x00\x00\x01")
    path = _mcap_with(
        tmp_path / "bad.mcap", {joints[0].topic: ("sensor_msgs/msg/JointState", "ros2msg", text)}, messages
    )
    report = inspect_recording(path)
    (topic,) = report["topics"]
    assert topic["count"] == len(joints)
    assert any(p.startswith(f"topic {joints[0].topic}: 1 messages cannot be decoded") for p in report["problems"])
    assert np.isclose(topic["median_rate_hz"], 100.0)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p.write_bytes(b""), "empty file"),
        (lambda p: p.write_bytes(bytes(range(256)) * 4), "not a recording"),
        (lambda p: p.write_text("hello"), "not a recording"),
        (lambda p: None, "not found"),
        (lambda p: p.mkdir(), "directory without metadata"),
    ],
    ids=["empty", "random", "text", "nonexistent", "directory"],
)
def test_inputs_that_are_not_recordings_raise_one_line_errors(tmp_path: Path, make, match: str) -> None:
    path = tmp_path / "input.txt"
    make(path)
    with pytest.raises(RecordingError, match=match) as info:
        inspect_recording(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_simulated_sessions_inspect_cleanly_in_every_format(tmp_path: Path) -> None:
    """Cross-check with the simulator: each format it writes inspects without a problem (a simulator that
    cannot be imported fails here: it is armpipe's own)."""
    from pipeline import simulate

    counts = {}
    for fmt in simulate.FORMATS:
        out = tmp_path / (f"sim_{fmt}" + (".mcap" if fmt.startswith("mcap") else ".bag" if fmt == "bag" else ""))
        if fmt.startswith("rosbag2"):
            out = tmp_path / f"sim_{fmt.replace('-', '_')}"
        config = simulate.SimConfig(duration_s=1.0, width=64, height=48, fmt=fmt, events=False)
        result = simulate.simulate_session(out, config)
        report = inspect_recording(result.recording)
        assert not report["truncated"], fmt
        assert not [p for p in report["problems"] if not p.startswith("note:")], (fmt, report["problems"])
        counts[fmt] = {t["name"]: t["count"] for t in report["topics"]}
        assert counts[fmt][TOPICS["color"][0]] == result.n_frames
    assert all(c == next(iter(counts.values())) for c in counts.values())


# -- message content ------------------------------------------------------------------------------------------
def _images_mcap(path: Path, images: list[dict]) -> Path:
    """An MCAP of sensor_msgs/Image messages on the color topic, each built field by field (any sizes)."""
    builder = Builder(ros1=False)
    types = builder.store.types
    text = builder.store.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)[0].encode()
    messages = []
    for i, fields in enumerate(images):
        stamp = 1_000_000_000 + i * 33_333_333
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000),
            frame_id="camera",
        )
        msg = types["sensor_msgs/msg/Image"](header=header, is_bigendian=0, **fields)
        messages.append((TOPICS["color"][0], stamp, bytes(builder.store.serialize_cdr(msg, "sensor_msgs/msg/Image"))))
    return _mcap_with(path, {TOPICS["color"][0]: ("sensor_msgs/msg/Image", "ros2msg", text)}, messages)


def _image(width: int, height: int, encoding: str, step: int, size: int) -> dict:
    return {"width": width, "height": height, "encoding": encoding, "step": step, "data": np.zeros(size, np.uint8)}


def _content_problems(problems: list[str], topic: str) -> list[str]:
    return [p for p in problems if p.startswith(f"topic {topic}: ")]


def test_images_whose_step_or_data_do_not_fit_their_size_are_counted_with_the_first_reason(tmp_path: Path) -> None:
    images = [
        _image(4, 3, "rgb8", 12, 36),
        _image(4, 3, "rgb8", 16, 48),  # padded rows
        _image(4, 3, "bgr8", 12, 40),  # more data than needed
        _image(4, 3, "16UC1", 8, 24),
        _image(4, 3, "rgb8", 12, 35),  # one byte short
        _image(4, 3, "rgb8", 11, 33),  # step below a row, data to match
        _image(4, 3, "yuv422", 8, 24),
        _image(4, 3, "mono8", 4, 0),
    ]
    problems = inspect_recording(_images_mcap(tmp_path / "images.mcap", images))["problems"]
    assert _content_problems(problems, TOPICS["color"][0]) == [
        f"topic {TOPICS['color'][0]}: 4 of 8 images cannot be read as pixels "
        "(first: 4x3 rgb8 image: 35 bytes of data, step x height needs 36)"
    ]


def test_a_step_below_a_row_is_named_with_the_image_size(tmp_path: Path) -> None:
    problems = inspect_recording(_images_mcap(tmp_path / "s.mcap", [_image(4, 3, "bgr8", 11, 33)] * 3))["problems"]
    assert (
        f"topic {TOPICS['color'][0]}: 3 of 3 images cannot be read as pixels (first: 4x3 bgr8 image: step 11 is "
        "less than a row (12 bytes))" in problems
    )


def _joint_events(edits: dict[int, dict]) -> list[Event]:
    """The sample stream's joint states, message i's fields updated with ``edits[i]``."""
    joints = [e for e in sample_stream(duration_s=0.2) if e.topic == TOPICS["joint_states"][0]]
    return [replace(e, fields={**e.fields, **edits[i]}) if i in edits else e for i, e in enumerate(joints)]


def _position(**values: float) -> np.ndarray:
    position = np.zeros(len(MESSAGE_JOINT_ORDER))
    for name, value in values.items():
        position[MESSAGE_JOINT_ORDER.index(name)] = value
    return position


@pytest.mark.parametrize("fmt", ["mcap-ros2", "ros1-bag"])
def test_joint_states_that_lack_robot_joints_or_hold_nan_are_counted(tmp_path: Path, fmt: str) -> None:
    without_3 = [name for name in MESSAGE_JOINT_ORDER if name != "joint_3"]
    edits = {
        1: {"position": _position(joint_2=np.nan)},
        2: {"position": _position(joint_2=np.nan, joint_5=np.inf)},
        3: {"position": _position(joint_2=np.nan)},
        4: {"position": _position(gripper=np.nan)},  # not a robot joint: not looked at
        6: {"names": without_3, "position": np.zeros(6)},
        7: {"names": without_3, "position": np.zeros(6)},
        9: {"position": np.zeros(5)},
    }
    events = _joint_events(edits)
    topic = TOPICS["joint_states"][0]
    problems = inspect_recording(write_recording(events, recording_path(tmp_path, fmt), fmt))["problems"]
    assert _content_problems(problems, topic) == [
        f"topic {topic}: 2 of 20 samples lack robot joints (first: lacks joint_3 (it has {', '.join(without_3)}))",
        f"topic {topic}: 1 of 20 samples have fewer positions than names (first: 7 names, 5 positions)",
        f"topic {topic}: 3 of 20 samples have NaN or infinite positions (joint_2: 3, joint_5: 1)",
    ]


def test_joint_names_are_checked_against_the_params_robot(tmp_path: Path) -> None:
    path = write_recording(_joint_events({}), tmp_path / "j.mcap", "mcap-ros2")
    topic = TOPICS["joint_states"][0]
    assert _content_problems(inspect_recording(path)["problems"], topic) == []
    renamed = yaml.safe_load(DEFAULT_ROBOT.read_text())
    for i, joint in enumerate(renamed["joints"]):
        joint["name"] = f"axis_{i + 1}"
    (tmp_path / "axes.yaml").write_text(yaml.safe_dump(renamed))
    problems = inspect_recording(path, params_from_dict({"robot": "axes.yaml"}, base_dir=tmp_path))["problems"]
    assert any(
        p.startswith(f"topic {topic}: 20 of 20 samples lack robot joints (first: lacks axis_1, ") for p in problems
    )
    problems = inspect_recording(path, params_from_dict({"robot": "gone.yaml"}, base_dir=tmp_path))["problems"]
    assert any(p.startswith("note: joint names are not checked: ") and "gone.yaml" in p for p in problems)
    assert _content_problems(problems, topic) == []


def test_repeated_header_stamps_are_reported(tmp_path: Path) -> None:
    events = sample_stream(duration_s=1.0)
    color = TOPICS["color"][0]
    stamps = [e.fields["stamp"] for e in events if e.topic == color]
    events = _retimed(events, color, {4: stamps[3], 9: stamps[8], 20: stamps[5]})
    problems = inspect_recording(write_recording(events, tmp_path / "d.mcap", "mcap-ros2"))["problems"]
    assert f"topic {color}: 3 of 30 messages repeat an earlier header stamp (duplicate stamps)" in problems
