"""pipeline.ingest.single_pass: the one-pass reading engine gives the same frames whatever its threads."""

from __future__ import annotations

import pandas as pd
import pytest
from frames import pandas_of


def test_ingest_gives_the_same_frames_whatever_the_threads(small_session, repo_params):
    """Detection tracks the LED from frame to frame on one thread, in frame order, with its FK hint from the
    joints read before each frame: the frames table (detections, crops, thumbnails, depth windows) is
    byte-identical with one or two decoding threads and run after run."""
    from pipeline.stages.ingest import ingest_stage  # ingest_recording with the stage's params and FK hint

    robot = repo_params.load_robot()
    runs = [pandas_of(ingest_stage(small_session, repo_params, robot, threads=t).frames) for t in (2, 1, 2)]
    for other in runs[1:]:
        pd.testing.assert_frame_equal(runs[0], other)


def test_mono_color_frames_are_led_not_found_and_said_so(tmp_path, repo_params):
    """A mono8 color topic decodes, but the LED is found by its red halo: every frame is led_not_found, and
    the recording's problems say why (not a silent 0 % accepted)."""
    from dataclasses import replace

    import numpy as np
    from recording_writers import TOPICS, sample_stream, write_recording

    from pipeline.ingest.single_pass import ingest_recording

    events = sample_stream(duration_s=0.5)
    color = TOPICS["color"][0]
    mono = [
        replace(e, fields={**e.fields, "encoding": "mono8", "pixels": np.ascontiguousarray(e.fields["pixels"][..., 0])})
        if e.topic == color
        else e
        for e in events
    ]
    p = repo_params
    joints = p.load_robot().joint_names
    result = ingest_recording(
        write_recording(mono, tmp_path / "mono.mcap", "mcap-ros2"), p.topics, p.sync, p.detect, joints
    )
    n = sum(e.topic == color for e in events)
    assert len(result.frames) == n and not result.frames["led_found"].any()
    said = [line for line in result.problems if "single-channel (mono)" in line]
    assert said == [
        f"topic {color} (color): {n} frames are single-channel (mono): the LED is found by its red halo, which mono "
        "frames do not show, so they are led_not_found"
    ]
    rgb = ingest_recording(
        write_recording(events, tmp_path / "rgb.mcap", "mcap-ros2"), p.topics, p.sync, p.detect, joints
    )
    assert not [line for line in rgb.problems if "mono" in line]


@pytest.mark.parametrize(
    ("model", "d", "reason"),
    [
        ("kannala_brandt", [0.1, 0.01, 0.0, 0.0], "distortion model 'kannala_brandt' is not supported"),
        ("plumb_bob", [0.1, 0.01, 0.0], "plumb_bob distortion needs 4, 5, 8, 12 or 14 coefficients, got 3"),
        ("plumb_bob", [float("nan"), 0.0, 0.0, 0.0, 0.0], "CameraInfo D holds values that are not finite numbers"),
    ],
    ids=["unknown-model", "three-coefficients", "nan"],
)
def test_a_camera_info_whose_distortion_cannot_be_undone_is_refused_naming_the_recording(
    tmp_path, repo_params, model, d, reason
):
    """Refused at ingest, as a camera_info without a focal length is, with the recording and topic named (it
    surfaced in locate as 'skipped camera_info: ...', naming no file)."""
    from dataclasses import replace

    from recording_writers import TOPICS, sample_stream, write_recording

    from pipeline.errors import DataError
    from pipeline.ingest.single_pass import ingest_recording

    info = TOPICS["camera_info"][0]
    events = [
        replace(e, fields={**e.fields, "model": model, "d": d}) if e.topic == info else e
        for e in sample_stream(duration_s=0.3)
    ]
    path = write_recording(events, tmp_path / "odd_camera.mcap", "mcap-ros2")
    p = repo_params
    with pytest.raises(DataError) as refused:
        ingest_recording(path, p.topics, p.sync, p.detect, p.load_robot().joint_names)
    assert str(refused.value).startswith(f"{path}: topic {info}: {reason}"), str(refused.value)
