"""``armpipe report`` (DVC stage ``report``): qa/ from what the stages wrote, the same as ``armpipe run``'s:
the split samples (data/samples.parquet), every recording's summary entry (data/gate_summary.json), the frames'
evidence (data/ingest/), the calibration and the metrics."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pipeline import __version__
from pipeline.errors import DataError
from pipeline.io.store import GATE_SUMMARY, read_index, read_ingest, read_json, read_table
from pipeline.io.summary import batch_summary, read_recording_summaries
from pipeline.params import Params
from pipeline.report.qa_files import write_qa


def dvc_report(data: Path, params: Params, out: Path, metrics_path: Path | None) -> None:
    """qa/ from the stage outputs: the same summary and report as ``armpipe run``."""
    from pipeline.ingest.evidence import BatchEvidence, frame_evidence
    from pipeline.params import wants_calibration
    from pipeline.report import select_contact_sheet_frames
    from pipeline.split.trajectories import split_balance

    cal_dir = data / "calibration" if wants_calibration(params) else None
    samples_path = data / "samples.parquet"
    samples = read_table(samples_path, "samples")
    try:
        balance = split_balance(samples) if len(samples) else {}
    except DataError as err:  # "samples lack columns ...": name the file
        raise DataError(err.problem, path=samples_path) from err
    entries = read_recording_summaries(data / GATE_SUMMARY)
    summary = batch_summary(entries, samples, params, balance, __version__)
    if cal_dir is not None:
        from pipeline.calibration.adopt import add_summary

        summary = add_summary(summary, cal_dir, params)
    wanted = set(select_contact_sheet_frames(samples)) if len(samples) else set()
    shown = sorted({r for r, _ in wanted} & set(read_index(data / "ingest")["recordings"]))
    # each recording's evidence is read for the frames the sheet shows only (BatchEvidence.pick in write_qa)
    evidence = BatchEvidence({rec: frame_evidence(read_ingest(data / "ingest" / rec, evidence=False)) for rec in shown})
    metrics = None
    figures: list[Path] = []
    if metrics_path is not None and metrics_path.exists():
        metrics = read_json(metrics_path, "the evaluate stage's metrics")
        fig_dir = metrics_path.parent / "figures"
        figures = sorted(fig_dir.glob("*.png")) if fig_dir.exists() else []
        summary = replace(summary, metrics=metrics)
    write_qa(out, samples, summary, evidence, params, metrics, figures, cal_dir)
