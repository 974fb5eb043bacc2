"""What the DVC stage commands share: the per-recording results rebuilt from the stages' hand-offs on disk
(pipeline.io.store), as the run path has them after its first pass."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params
from pipeline.records import Failure, RecordingResult


def results_from_disk(ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params) -> list:
    """The per-recording results as the run path has them after its first pass (before any calibration)."""
    from pipeline.params import first_pass_params
    from pipeline.stages.recording import result_from_stages

    params = first_pass_params(params)
    from pipeline.io.store import read_index, read_ingest, read_locate, read_sync

    robot = params.load_robot()
    index = read_index(ingest_dir)
    results: list[RecordingResult | Failure] = []
    for rec in index["recordings"]:
        ing = read_ingest(ingest_dir / rec)
        results.append(result_from_stages(ing, read_sync(sync_dir, rec), read_locate(locate_dir, rec), params, robot))
    results.extend(Failure(f["recording"], f["path"], f["error"]) for f in index["failed"])
    return results


def calibrated(results: list, params: Params, calibration_dir: Path | None) -> list:
    from pipeline.params import wants_calibration
    from pipeline.stages.calibrate import apply_calibration

    if calibration_dir is None or not wants_calibration(params):
        return results
    from pipeline.calibration.fit import load_calibration

    calibration = load_calibration(calibration_dir)
    robot = params.load_robot()
    return [apply_calibration(r, params, robot, calibration) if isinstance(r, RecordingResult) else r for r in results]


def by_name(r: RecordingResult) -> str:
    return r.recording
