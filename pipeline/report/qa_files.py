"""The qa/ folder: summary.json and report.html, from the batch's samples, summary and frame evidence."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.io.frame import Frame
from pipeline.io.summary import BatchSummary, write_summary
from pipeline.params import Params
from pipeline.records import FrameEvidence


def write_qa(
    qa_dir: Path,
    samples: Frame,
    summary: BatchSummary,
    evidence: Mapping[tuple[str, int], FrameEvidence],
    params: Params,
    metrics: dict | None,
    figures: Sequence[Path],
    calibration_dir: Path | None = None,
    verdict: list | None = None,
    dwells: Frame | None = None,
) -> None:
    """qa/summary.json, then qa/report.html with the contact sheet's frames' evidence (each written atomically).

    ``dwells``: the samples' :func:`pipeline.split.dwells.average_dwells`, when the caller has them (``armpipe run``
    wrote dwells.parquet from them); computed here otherwise."""
    from pipeline.ingest.evidence import pick_evidence
    from pipeline.report import select_contact_sheet_frames, write_report

    write_summary(qa_dir / "summary.json", summary)
    wanted = select_contact_sheet_frames(samples) if len(samples) else []
    shown = pick_evidence(evidence, wanted)
    kwargs: dict[str, Any] = {}
    if params.qa is not None and not isinstance(params.qa, dict):
        kwargs["qa"] = params.qa
    cal_file = calibration_dir / "calibration.json" if calibration_dir is not None else None
    if cal_file is not None and cal_file.is_file():
        calibration = json.loads(cal_file.read_text(encoding="utf-8"))
        if calibration.get("world_to_camera_link"):
            kwargs["calibration"] = calibration
    kwargs["dwells"] = _dwells(samples, params) if dwells is None else dwells
    write_report(qa_dir / "report.html", samples, summary.to_dict(), shown, metrics, figures, verdict=verdict, **kwargs)


def _dwells(samples: Frame, params: Params) -> Frame | None:
    """dwells.parquet's rows, computed from the samples as the split stage does (both paths then show the same
    dwells without the report reading another file); None when the samples lack a column they need."""
    from pipeline.split.dwells import REQUIRED_COLUMNS, average_dwells

    if any(c not in samples.columns for c in REQUIRED_COLUMNS):
        return None
    return average_dwells(samples, params.split, params.dwells)
