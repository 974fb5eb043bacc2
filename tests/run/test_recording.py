"""pipeline.run.recording: one recording's processing never raises for bad input, and its one-line reason
names the recording whichever stage found the problem."""

from __future__ import annotations

import pytest

from pipeline.errors import DataError
from pipeline.records import Failure
from pipeline.run import recording


@pytest.mark.parametrize(
    ("error", "line"),
    [
        (DataError("camera_info: something later stages refuse"), "{path}: camera_info: something later stages refuse"),
        (DataError("no depth", topic="/depth"), "{path}: topic /depth: no depth"),
        (DataError("cut short", path="/elsewhere/x.mcap"), "/elsewhere/x.mcap: cut short"),  # its own path kept
    ],
    ids=["no-path", "topic-only", "own-path"],
)
def test_a_stage_error_without_a_path_is_named_after_the_recording(monkeypatch, tmp_path, error, line) -> None:
    path = str(tmp_path / "session.mcap")

    def refuse(*_args, **_kwargs):
        raise error

    monkeypatch.setattr(recording, "process_recording", refuse)
    failure = recording.process_one(path, params=None, robot=None)  # type: ignore[arg-type]
    assert isinstance(failure, Failure)
    assert (failure.recording, failure.path, failure.error) == ("session", path, line.format(path=path))
