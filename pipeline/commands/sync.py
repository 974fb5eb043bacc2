"""``armpipe sync`` (DVC stages ``sync@<recording>``): joints at each color frame, data/sync/<recording>/ from
data/ingest/<recording>/."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pipeline.params import Params


def dvc_sync(ingest_dir: Path, params: Params, out: Path, recordings: Sequence[str] = ()) -> None:
    """Sync ``recordings`` (default: every recording under ``ingest_dir``), each into out/<recording>/."""
    from pipeline.io.store import ingest_failed, read_ingest, recording_names, write_skipped, write_sync
    from pipeline.params import first_pass_params
    from pipeline.stages.sync import sync_stage

    sync = first_pass_params(params).sync
    offset = float(sync.camera_time_offset_s)
    for rec in recordings or recording_names(ingest_dir):
        if ingest_failed(ingest_dir / rec):
            write_skipped(out / rec, rec)
        else:
            write_sync(sync_stage(read_ingest(ingest_dir / rec, evidence=False), sync, offset), out / rec)
