"""One recording through the in-memory chain (ingest -> sync -> locate -> gate), for ``armpipe run`` and its
workers."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.geometry.robot import Robot
from pipeline.params import Params
from pipeline.records import Failure, RecordingResult

log = logging.getLogger(__name__)


def process_recording(path: str | Path, params: Params, robot: Robot, *, threads: int = 2) -> RecordingResult:
    """ingest -> sync -> locate -> gate for one recording, in memory."""
    from pipeline.stages.ingest import ingest_stage
    from pipeline.stages.recording import finish_recording

    ing = ingest_stage(path, params, robot, threads=threads)
    return finish_recording(ing, params, robot)


def process_one(path: str, params: Params, robot: Robot, threads: int = 2) -> RecordingResult | Failure:
    """One recording, never raising for bad input: a :class:`Failure` carries the one-line reason."""
    from pipeline.readers import recording_name

    start = time.perf_counter()
    try:
        result = process_recording(path, params, robot, threads=threads)
        log.debug("recording %s took %.2f s (process %d, %d threads)", result.recording,
                  time.perf_counter() - start, os.getpid(), threads)  # fmt: skip
        return result
    except PipelineError as err:
        return Failure(recording_name(path), str(path), str(err))
    except Exception as err:  # a bug or an unforeseen damage: still one line, and the batch goes on
        return Failure(recording_name(path), str(path), f"{path}: unexpected {type(err).__name__}: {err}")
