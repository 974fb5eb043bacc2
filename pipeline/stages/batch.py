"""The batch's hand-off after the per-recording stages: every usable recording's samples in one table with
trajectories and splits assigned, the QA summary, and the frames' evidence for the report."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pipeline import __version__
from pipeline.io.tables import STATUSES, empty_frame
from pipeline.params import Params
from pipeline.records import Failure, FrameEvidence, RecordingResult

EXIT_OK = 0
EXIT_SOME_FAILED = 3
EXIT_NONE_USABLE = 4
SUMMARY_PARAM_SECTIONS = ("topics", "camera", "sync", "gate", "split", "detect", "depth")


@dataclass
class BatchOutcome:
    samples: pd.DataFrame
    summary: dict[str, Any]
    failures: list[Failure]
    evidence: dict[tuple[str, int], FrameEvidence] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if not self.summary["recordings"] or all(not r["ok"] for r in self.summary["recordings"].values()):
            return EXIT_NONE_USABLE
        return EXIT_SOME_FAILED if self.failures else EXIT_OK


def combine(results: Sequence[RecordingResult | Failure], params: Params) -> BatchOutcome:
    """Samples of every usable recording, trajectories and splits assigned, plus the QA summary."""
    from pipeline.split.trajectories import split_balance
    from pipeline.stages.split import split_stage
    from pipeline.stages.summarize import status_counts

    ok = sorted((r for r in results if isinstance(r, RecordingResult)), key=lambda r: r.recording)
    failures = [r for r in results if isinstance(r, Failure)]
    frames = [r.samples for r in ok]
    samples = pd.concat(frames, ignore_index=True) if frames else empty_frame("samples")
    samples = split_stage(samples, params.split)
    recordings: dict[str, Any] = {r.recording: r.summary for r in ok}
    for f in failures:
        recordings[f.recording] = {
            "path": f.path,
            "ok": False,
            "error": f.error,
            "frames": 0,
            "counts": dict.fromkeys(STATUSES, 0),
            "problems": [f.error],
        }
    counts = status_counts(samples["status"])
    problems = [f"{name}: {p}" for name, rec in sorted(recordings.items()) for p in rec.get("problems", [])]
    summary = {
        "armpipe_version": __version__,
        "params": {k: params.section(k) for k in SUMMARY_PARAM_SECTIONS},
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
    evidence = {(r.recording, i): e for r in ok for i, e in r.evidence.items()}
    return BatchOutcome(samples=samples, summary=summary, failures=failures, evidence=evidence)
