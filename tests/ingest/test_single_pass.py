"""pipeline.ingest.single_pass: the one-pass reading engine gives the same frames whatever its threads."""

from __future__ import annotations

import pandas as pd


def test_ingest_gives_the_same_frames_whatever_the_threads(small_session, repo_params):
    """Detection tracks the LED from frame to frame on one thread, in frame order, with its FK hint from the
    joints read before each frame: the frames table (detections, crops, thumbnails, depth windows) is
    byte-identical with one or two decoding threads and run after run."""
    from pipeline.ingest.single_pass import ingest_recording

    robot, p = repo_params.load_robot(), repo_params
    runs = [
        ingest_recording(
            small_session, p.topics, p.sync, p.detect, robot.joint_names, threads=t, robot=robot, camera_params=p.camera
        ).frames
        for t in (2, 1, 2)
    ]
    for other in runs[1:]:
        pd.testing.assert_frame_equal(runs[0], other)
