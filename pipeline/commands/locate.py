"""``armpipe locate`` (DVC stages ``locate@<recording>``): depth and world positions of the LED,
data/locate/<recording>/ from data/ingest/<recording>/."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pipeline.params import Params


def dvc_locate(ingest_dir: Path, params: Params, out: Path, recordings: Sequence[str] = ()) -> None:
    """Locate ``recordings`` (default: every recording under ``ingest_dir``), each into out/<recording>/."""
    from pipeline.io.store import ingest_failed, read_ingest, recording_names, write_locate, write_skipped
    from pipeline.params import first_pass_params
    from pipeline.stages.locate import locate_stage

    camera = first_pass_params(params).camera
    for rec in recordings or recording_names(ingest_dir):
        if ingest_failed(ingest_dir / rec):
            write_skipped(out / rec, rec)
        else:
            located = locate_stage(read_ingest(ingest_dir / rec), params.depth, camera, detect=params.detect)
            write_locate(located, out / rec)
