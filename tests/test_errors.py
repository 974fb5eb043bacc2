"""pipeline.errors: one root, rendered file -> topic -> problem, and the exit code each kind of error gives."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.errors import (
    ConfigError,
    DamageError,
    DataError,
    DecodeError,
    OutputError,
    PipelineError,
    RecordingError,
)


def test_the_message_names_the_file_then_the_topic_then_the_problem():
    err = DecodeError("step 960 != width 320 * 3", path=Path("/data/a.mcap"), topic="/camera/color/image_raw")
    assert str(err) == "/data/a.mcap: topic /camera/color/image_raw: step 960 != width 320 * 3"
    assert (err.path, err.topic) == ("/data/a.mcap", "/camera/color/image_raw")
    assert err.problem == "step 960 != width 320 * 3"
    assert str(DataError("no frames", path="b.bag")) == "b.bag: no frames"
    assert str(ConfigError("gate.allow_rmse must be > 0")) == "gate.allow_rmse must be > 0"


@pytest.mark.parametrize(
    ("kind", "code"),
    [(ConfigError, 2), (RecordingError, 2), (DecodeError, 2), (DataError, 2), (DamageError, 2), (OutputError, 1)],
)
def test_every_error_is_a_pipeline_error_with_its_exit_code(kind, code):
    with pytest.raises(PipelineError, match=r"^x\.mcap: bad$") as info:
        raise kind("bad", path="x.mcap")
    assert type(info.value) is kind and info.value.exit_code == code
