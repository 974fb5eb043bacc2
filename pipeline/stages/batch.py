"""The batch's hand-off after the per-recording stages: every usable recording's samples in one table with
trajectories and splits assigned, the QA summary (pipeline.io.summary builds it), and the frames' evidence for
the report."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from pipeline import __version__
from pipeline.ingest.evidence import BatchEvidence
from pipeline.io.frame import Frame, as_frame
from pipeline.io.summary import BatchSummary, batch_summary, failed_summary
from pipeline.io.tables import empty_frame
from pipeline.params import Params
from pipeline.records import Failure, FrameEvidence, RecordingResult

EXIT_OK = 0
EXIT_SOME_FAILED = 3
EXIT_NONE_USABLE = 4


@dataclass
class BatchOutcome:
    samples: Frame
    summary: BatchSummary
    failures: list[Failure]
    evidence: Mapping[tuple[str, int], FrameEvidence] = field(default_factory=dict)
    verdict: list = field(default_factory=list)  # the QA report's verdict reasons (empty: every check met)
    published: bool = True  # False: nothing usable, the previous outputs in --out were kept

    @property
    def exit_code(self) -> int:
        if not self.summary.usable:
            return EXIT_NONE_USABLE
        return EXIT_SOME_FAILED if self.failures else EXIT_OK


def combine(results: Sequence[RecordingResult | Failure], params: Params) -> BatchOutcome:
    """Samples of every usable recording, trajectories and splits assigned, plus the QA summary."""
    from pipeline.split.trajectories import split_balance
    from pipeline.stages.split import split_stage

    ok = sorted((r for r in results if isinstance(r, RecordingResult)), key=lambda r: r.recording)
    failures = [r for r in results if isinstance(r, Failure)]
    frames = [as_frame(r.samples) for r in ok]
    samples = Frame.concat(frames) if frames else empty_frame("samples")
    samples = split_stage(samples, params.split, params.load_robot())
    entries = {r.recording: r.summary for r in ok}
    entries.update({f.recording: failed_summary(f.path, f.error) for f in failures})
    balance = split_balance(samples) if len(samples) else {}
    summary = batch_summary(entries, samples, params, balance, __version__)
    evidence = BatchEvidence({r.recording: r.evidence for r in ok})  # read from disk where it is there, when shown
    return BatchOutcome(samples=samples, summary=summary, failures=failures, evidence=evidence)
