"""``armpipe split`` (DVC stage ``split``): trajectories and splits, data/samples.parquet, data/splits/ and the
dwells' averaged samples, data/dwells.parquet."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params
from pipeline.split.dwells import write_dwells
from pipeline.split.trajectories import write_dataset


def dvc_split(samples_path: Path, params: Params, out: Path) -> None:
    """Trajectories and splits over the gated samples -> out/samples.parquet, out/splits/, out/dwells.parquet."""
    from pipeline.errors import DataError
    from pipeline.io.store import read_table
    from pipeline.stages.split import split_stage

    try:
        samples = split_stage(read_table(samples_path, "samples"), params.split, params.load_robot())
    except DataError as err:
        if err.path is not None:
            raise
        raise DataError(err.problem, path=samples_path) from err  # "samples lack columns ...": name the file
    write_dataset(samples, out)
    write_dwells(samples, params.split, params.dwells, out)
