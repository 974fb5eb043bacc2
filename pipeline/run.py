"""`armpipe run`: every stage, end to end, for a batch of recordings."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import __version__
from pipeline.atomic import remove_stale_temporaries, write_json_atomic
from pipeline.batch import Failure, process_batch
from pipeline.params import Params
from pipeline.schema import STATUSES, empty_frame, write_parquet
from pipeline.stages import RecordingResult

EXIT_OK = 0
EXIT_SOME_FAILED = 3
EXIT_NONE_USABLE = 4


@dataclass
class BatchOutcome:
    samples: pd.DataFrame
    summary: dict[str, Any]
    failures: list[Failure]
    crops: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if not self.summary["recordings"] or all(not r["ok"] for r in self.summary["recordings"].values()):
            return EXIT_NONE_USABLE
        return EXIT_SOME_FAILED if self.failures else EXIT_OK


def combine(results: Sequence[RecordingResult | Failure], params: Params) -> BatchOutcome:
    """Samples of every usable recording, trajectories and splits assigned, plus the QA summary."""
    from pipeline.split import assign_splits, assign_trajectories, split_balance

    ok = [r for r in results if isinstance(r, RecordingResult)]
    failures = [r for r in results if isinstance(r, Failure)]
    frames = [r.samples for r in sorted(ok, key=lambda r: r.recording)]
    samples = pd.concat(frames, ignore_index=True) if frames else empty_frame("samples")
    if len(samples):
        samples["trajectory_id"] = pd.array(assign_trajectories(samples, params).to_numpy(), dtype="Int64")
        samples["split"] = assign_splits(samples, params).astype(object).where(lambda s: s.notna(), None)
    recordings: dict[str, Any] = {}
    for r in sorted(ok, key=lambda r: r.recording):
        recordings[r.recording] = r.summary
    for f in failures:
        recordings[f.recording] = {
            "path": f.path,
            "ok": False,
            "error": f.error,
            "frames": 0,
            "counts": dict.fromkeys(STATUSES, 0),
            "problems": [f.error],
        }
    counts = {s: int((samples["status"] == s).sum()) for s in STATUSES}
    problems = [f"{name}: {p}" for name, rec in recordings.items() for p in rec.get("problems", [])]
    summary = {
        "armpipe_version": __version__,
        "params": {k: params.raw[k] for k in ("topics", "sync", "gate", "split", "detect", "depth")},
        "recordings": dict(sorted(recordings.items())),
        "totals": {
            "recordings": len(recordings),
            "failed": len(failures),
            "frames": len(samples),
            "counts": counts,
            "accepted_fraction": float(counts["accepted"] / len(samples)) if len(samples) else 0.0,
        },
        "split_balance": split_balance(samples) if len(samples) else {},
        "metrics": None,
        "problems": problems,
    }
    crops = {(r.recording, i): c for r in ok for i, c in r.crops.items()}
    return BatchOutcome(samples=samples, summary=summary, failures=failures, crops=crops)


def check_unique_names(paths: Sequence[Path]) -> None:
    """Outputs name recordings by stem: two recordings with one stem cannot share a batch."""
    from pipeline.errors import ConfigError
    from pipeline.readers import recording_name

    seen: dict[str, Path] = {}
    for p in paths:
        name = recording_name(p)
        if name in seen:
            raise ConfigError(
                f"recordings {seen[name]} and {p} share the name {name!r}; outputs name recordings by stem"
            )
        seen[name] = p


def write_dataset(outcome: BatchOutcome, out_dir: Path) -> None:
    from pipeline.split import write_splits

    write_parquet(outcome.samples, out_dir / "samples.parquet", "samples")
    write_splits(outcome.samples, out_dir / "splits")


def run_batch(
    paths: Sequence[Path],
    params: Params,
    out_dir: Path,
    *,
    skip_train: bool = False,
    cluster: str | None = None,
    on_recording: Callable[[RecordingResult | Failure], None] | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> BatchOutcome:
    """Process ``paths`` and leave the CONTRACT's outputs under ``out_dir`` (each file written atomically)."""
    check_unique_names(paths)
    robot = params.load_robot()
    remove_stale_temporaries(out_dir)  # a killed earlier run's half files never count as outputs
    stage = on_stage or (lambda name: None)
    stage("ingest -> sync -> detect -> gate")
    results = process_batch(paths, params, robot, cluster=cluster, on_done=on_recording)
    stage("split")
    outcome = combine(results, params)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_dataset(outcome, out_dir)
    metrics = None
    figures: list[Path] = []
    if not skip_train and (outcome.samples["split"] == "train").any():
        from pipeline.evaluate import evaluate_models
        from pipeline.train import train_models

        stage("train")
        train_models(out_dir / "splits", params, out_dir / "models")
        stage("evaluate")
        metrics = evaluate_models(out_dir / "models", out_dir / "splits", params, out_dir)
        figures = sorted((out_dir / "figures").glob("*.png")) if (out_dir / "figures").exists() else []
        outcome.summary["metrics"] = metrics
    elif not skip_train:
        outcome.summary["problems"].append("no accepted training rows: models not trained")
    stage("report")
    write_qa(outcome, out_dir / "qa", metrics, figures)
    return outcome


def write_qa(outcome: BatchOutcome, qa_dir: Path, metrics: dict | None, figures: Sequence[Path]) -> None:
    from pipeline.report import select_contact_sheet_frames, write_report

    write_json_atomic(qa_dir / "summary.json", outcome.summary)
    wanted = select_contact_sheet_frames(outcome.samples) if len(outcome.samples) else []
    crops = {k: outcome.crops[k] for k in wanted if k in outcome.crops}
    write_report(qa_dir / "report.html", outcome.samples, outcome.summary, crops, metrics, figures)
