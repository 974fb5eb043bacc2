"""Stage ``ingest``: read a recording once, decoding each image once; LED detection runs here, on the
decoded frame, so no later stage needs the images again (pipeline.ingest holds the reading engine)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pipeline.ingest import ingest_recording
from pipeline.params import Params
from pipeline.records import IngestResult


def ingest_stage(
    path: str | Path,
    params: Params,
    joint_names: tuple[str, ...],
    *,
    threads: int = 2,
    progress: Callable[[int], None] | None = None,
) -> IngestResult:
    """The ingest stage's sections only: topics, the depth pairing of sync, detect."""
    return ingest_recording(
        path, params.topics, params.sync, params.detect, joint_names, threads=threads, progress=progress
    )
