"""``armpipe calibrate --ingest ...`` (DVC stage ``calibrate``): the fit over the stages' hand-offs."""

from __future__ import annotations

from pathlib import Path

from pipeline.commands._disk import results_from_disk
from pipeline.io.atomic import write_json_atomic
from pipeline.params import Params
from pipeline.records import RecordingResult


def dvc_calibrate(ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path) -> None:
    """data/calibration/: fitted when params ask for it; otherwise a note saying none was asked for."""
    from pipeline.calibration.fit import CALIBRATION_DIR, write_calibration
    from pipeline.params import wants_calibration
    from pipeline.stages.calibrate import calibrate_stage

    if not wants_calibration(params):
        note = {"calibrated": False, "reason": "params ask for no calibration (calibrate.enabled is false)"}
        write_json_atomic(out / CALIBRATION_DIR / "calibration.json", note)
        return
    results = results_from_disk(ingest_dir, sync_dir, locate_dir, params)
    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, params.load_robot())
    write_calibration(calibration, out)
