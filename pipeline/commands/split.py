"""``armpipe split`` (DVC stage ``split``): trajectories and splits, data/samples.parquet and data/splits/."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params
from pipeline.split.trajectories import write_dataset


def dvc_split(samples_path: Path, params: Params, out: Path) -> None:
    """Trajectories and splits over the gated samples -> out/samples.parquet and out/splits/."""
    from pipeline.io.tables import read_parquet
    from pipeline.stages.split import split_stage

    write_dataset(split_stage(read_parquet(samples_path, "samples"), params.split), out)
