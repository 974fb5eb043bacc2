"""One recording through the in-memory chain (ingest -> sync -> locate -> gate), for ``armpipe run`` and its
workers."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from pipeline.errors import PipelineError
from pipeline.geometry.robot import Robot
from pipeline.params import Params
from pipeline.records import Failure, RecordingResult

log = logging.getLogger(__name__)
T = TypeVar("T")


def process_recording(path: str | Path, params: Params, robot: Robot, *, threads: int = 2) -> RecordingResult:
    """ingest -> sync -> locate -> gate for one recording, in memory."""
    from pipeline.stages.ingest import ingest_stage
    from pipeline.stages.recording import finish_recording

    ing = ingest_stage(path, params, robot, threads=threads)
    return finish_recording(ing, params, robot)


def process_one(path: str, params: Params, robot: Robot, threads: int = 2) -> RecordingResult | Failure:
    """One recording, never raising for bad input: a :class:`Failure` carries the one-line reason."""
    return _never_raising(path, threads, lambda: process_recording(path, params, robot, threads=threads))


def _never_raising(path: str, threads: int, work: Callable[[], T]) -> T | Failure:
    """``work()``, its time logged; bad input (or a bug, an unforeseen damage) as a one-line :class:`Failure`."""
    from pipeline.readers import recording_name

    start = time.perf_counter()
    unnamed = undecodable_name(path)
    if unnamed is not None:
        return unnamed
    try:
        result = work()
        log.debug("recording %s took %.2f s (process %d, %d threads)", recording_name(path),
                  time.perf_counter() - start, os.getpid(), threads)  # fmt: skip
        return result
    except PipelineError as err:  # its one line names the recording, whichever stage found the problem
        return Failure(recording_name(path), str(path), str(err) if err.path else f"{path}: {err}")
    except Exception as err:  # a bug or an unforeseen damage: still one line, and the batch goes on
        return Failure(recording_name(path), str(path), f"{path}: unexpected {type(err).__name__}: {err}")


def utf8_text(text: str) -> str:
    """``text`` as UTF-8 can hold it: bytes of a file name that were not UTF-8 (Python's surrogate escapes)
    written as ``\\xNN``."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def undecodable_name(path: str | Path) -> Failure | None:
    """A :class:`Failure` for a recording whose file name is not UTF-8 (a 0xff byte from a Latin-1 system):
    outputs name a recording by its file name, in UTF-8 files (Parquet, JSON, HTML), so it is refused before any
    work, under a visible escape of its name; None for a name UTF-8 holds."""
    from pipeline.readers import recording_name

    text = str(path)
    try:
        text.encode("utf-8")
        recording_name(path).encode("utf-8")
        return None
    except UnicodeEncodeError:
        pass
    shown = utf8_text(text)
    return Failure(
        utf8_text(recording_name(path)),
        shown,
        f"{shown}: the file name is not valid UTF-8 (outputs name a recording by its file name): rename it",
    )


# --- with the per-recording cache (pipeline.io.cache) ------------------------------------------------------


def build_entries(path: str, params: Params, robot: Robot, threads: int = 2) -> dict[str, dict[str, bytes]] | Failure:
    """What a worker runs for a recording the cache lacks: ingest, sync and locate, each stage's output as the
    files of its cache entry (``{stage: {file name: bytes}}``), or a :class:`Failure` (never raising for bad input).
    The parent writes them into its cache, so a worker needs no access to it (a cluster's need not)."""
    return _never_raising(path, threads, lambda: _entry_files(path, params, robot, threads))


def stage_writers(path: str | Path, params: Params, robot: Robot, threads: int) -> dict[str, Callable[[Path], object]]:
    """ingest, sync and locate of one recording, each stage's output as the writer of its entry folder (in
    stage order; the outputs live as long as the writers)."""
    from pipeline.io.store import write_ingest, write_locate, write_sync
    from pipeline.stages.ingest import ingest_stage
    from pipeline.stages.recording import sync_and_locate

    ing = ingest_stage(path, params, robot, threads=threads)
    synced, located = sync_and_locate(ing, params)
    return {
        "ingest": lambda d: write_ingest(ing, d),
        "sync": lambda d: write_sync(synced, d),
        "locate": lambda d: write_locate(located, d),
    }


def _entry_files(path: str, params: Params, robot: Robot, threads: int) -> dict[str, dict[str, bytes]]:
    import tempfile

    from pipeline.io.cache import entry_files

    writers = stage_writers(path, params, robot, threads)
    with tempfile.TemporaryDirectory(prefix="armpipe-entry-") as tmp:
        out = {}
        for stage, write in writers.items():
            write(Path(tmp) / stage)
            out[stage] = entry_files(Path(tmp) / stage)
        return out
