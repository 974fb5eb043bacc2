"""``armpipe calibrate --ingest ...`` (DVC stage ``calibrate``): the fit over what ingest, sync and locate wrote
(no gate runs here: pipeline.stages.calibrate says why none is needed)."""

from __future__ import annotations

from pathlib import Path

from pipeline.io.atomic import write_json_atomic
from pipeline.params import Params


def dvc_calibrate(ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path) -> None:
    """data/calibration/: fitted when params ask for it; otherwise a note saying none was asked for."""
    from pipeline.calibration.fit import CALIBRATION_DIR, write_calibration
    from pipeline.io.store import read_index, read_ingest, read_locate, read_sync
    from pipeline.params import first_pass_params, wants_calibration
    from pipeline.stages.calibrate import fit_calibration, input_from_stages

    if not wants_calibration(params):
        note = {"calibrated": False, "reason": "params ask for no calibration (calibrate.enabled is false)"}
        write_json_atomic(out / CALIBRATION_DIR / "calibration.json", note)
        return
    gate = first_pass_params(params).gate
    inputs = [
        input_from_stages(
            read_ingest(ingest_dir / rec, evidence=False), read_sync(sync_dir, rec), read_locate(locate_dir, rec), gate
        )
        for rec in read_index(ingest_dir)["recordings"]
    ]
    if not inputs:  # the run reports the failed recordings; nothing to calibrate from
        note = {"calibrated": False, "reason": "no usable recording to calibrate from"}
        write_json_atomic(out / CALIBRATION_DIR / "calibration.json", note)
        return
    write_calibration(fit_calibration(inputs, params, params.load_robot()), out)
