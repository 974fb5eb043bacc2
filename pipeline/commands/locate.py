"""``armpipe locate`` (DVC stage ``locate``): depth and world positions of the LED, from data/ingest/."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params


def dvc_locate(ingest_dir: Path, params: Params, out: Path) -> None:
    from pipeline.io.store import read_index, read_ingest, write_locate
    from pipeline.params import first_pass_params
    from pipeline.stages.locate import locate_stage

    camera = first_pass_params(params).camera
    recs = read_index(ingest_dir)["recordings"]
    write_locate(
        {rec: locate_stage(read_ingest(ingest_dir / rec), params.depth, camera, detect=params.detect) for rec in recs},
        out,
    )
