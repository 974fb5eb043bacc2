"""pipeline.records: the hand-off records cannot be changed by whoever receives them; the camera model's
intrinsics read from K."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from pipeline import records
from pipeline.records import CameraModel, Failure


def test_every_record_but_the_ingest_result_is_frozen():
    classes = {
        name: cls
        for name, cls in inspect.getmembers(records, inspect.isclass)
        if dataclasses.is_dataclass(cls) and cls.__module__ == records.__name__
    }
    assert {"CameraModel", "Message", "FrameEvidence", "RecordingResult", "Failure", "IngestResult"} <= set(classes)
    mutable = {name for name, cls in classes.items() if not cls.__dataclass_params__.frozen}
    assert mutable == {"IngestResult"}  # built up field by field while a recording is read
    failure = Failure("r", "/x/r.mcap", "r.mcap: truncated")
    with pytest.raises(dataclasses.FrozenInstanceError):
        failure.error = "other"  # type: ignore[misc]


def test_the_camera_models_intrinsics_are_ks_entries():
    K = np.array([[612.5, 0.0, 321.25], [0.0, 611.0, 238.5], [0.0, 0.0, 1.0]])
    cam = CameraModel(640, 480, K, np.zeros(5))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (612.5, 611.0, 321.25, 238.5)
    assert all(isinstance(v, float) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
    assert (cam.distortion_model, cam.frame_id) == ("plumb_bob", "")
