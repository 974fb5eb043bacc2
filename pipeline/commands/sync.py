"""``armpipe sync`` (DVC stage ``sync``): joints at each color frame, from data/ingest/."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params


def dvc_sync(ingest_dir: Path, params: Params, out: Path) -> None:
    from pipeline.io.store import read_index, read_ingest, write_sync
    from pipeline.params import first_pass_params
    from pipeline.stages.sync import sync_stage

    sync = first_pass_params(params).sync
    offset = float(sync.camera_time_offset_s)
    recs = read_index(ingest_dir)["recordings"]
    write_sync({rec: sync_stage(read_ingest(ingest_dir / rec), sync, offset) for rec in recs}, out)
