"""``armpipe report`` (DVC stage ``report``): qa/ from the stage outputs, the same as ``armpipe run``'s."""

from __future__ import annotations

from pathlib import Path

from pipeline.commands._disk import calibrated, results_from_disk
from pipeline.params import Params
from pipeline.report.qa_files import write_qa
from pipeline.stages.batch import combine


def dvc_report(data: Path, params: Params, out: Path, metrics_path: Path | None) -> None:
    """qa/ from the stage outputs: the same summary and report as ``armpipe run``."""
    import json

    from pipeline.io.tables import read_parquet
    from pipeline.params import wants_calibration

    cal_dir = data / "calibration" if wants_calibration(params) else None
    results = calibrated(results_from_disk(data / "ingest", data / "sync", data / "locate", params), params, cal_dir)
    outcome = combine(results, params)
    # the split stage's stored assignments are what the dataset holds (combine recomputes the same)
    outcome.samples = read_parquet(data / "samples.parquet", "samples")
    metrics = None
    figures: list[Path] = []
    if metrics_path is not None and metrics_path.exists():
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        fig_dir = metrics_path.parent / "figures"
        figures = sorted(fig_dir.glob("*.png")) if fig_dir.exists() else []
        outcome.summary["metrics"] = metrics
    write_qa(out, outcome.samples, outcome.summary, outcome.evidence, params, metrics, figures, cal_dir)
