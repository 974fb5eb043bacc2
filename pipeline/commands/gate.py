"""``armpipe gate`` (DVC stage ``gate``): the gated samples of every recording, data/gated.parquet."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline.commands._disk import by_name, calibrated, results_from_disk
from pipeline.io.tables import empty_frame, write_parquet
from pipeline.params import Params
from pipeline.records import RecordingResult


def dvc_gate(
    ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path, calibration_dir: Path | None = None
) -> None:
    results = calibrated(results_from_disk(ingest_dir, sync_dir, locate_dir, params), params, calibration_dir)
    parts = [r.samples for r in sorted((r for r in results if isinstance(r, RecordingResult)), key=by_name)]
    samples = pd.concat(parts, ignore_index=True) if parts else empty_frame("samples")
    write_parquet(samples, out, "samples")
