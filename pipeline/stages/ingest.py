"""Stage ``ingest``: read a recording once, decoding each image once; LED detection runs here, on the
decoded frame, so no later stage needs the images again (pipeline.ingest.single_pass holds the reading engine)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pipeline.geometry.robot import Robot
from pipeline.ingest.single_pass import ingest_recording
from pipeline.params import Params
from pipeline.records import IngestResult


def ingest_stage(
    path: str | Path,
    params: Params,
    robot: Robot,
    *,
    threads: int = 2,
    progress: Callable[[int], None] | None = None,
) -> IngestResult:
    """The ingest stage's sections only: topics, the depth pairing of sync, detect; the robot and the camera
    pose's params give the LED tracker its FK hint."""
    return ingest_recording(
        path,
        params.topics,
        params.sync,
        params.detect,
        robot.joint_names,
        threads=threads,
        progress=progress,
        robot=robot,
        camera_params=params.camera,
    )
