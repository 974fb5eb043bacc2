"""What every section reads: the samples as arrays, the summary, the per-recording counts and the QA thresholds.

Frame-level numbers come from ``samples`` (samples.parquet), the single source of truth; the summary supplies
what only the readers saw (inventory, sync, camera, errors, problems, parameters).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.report.common import Figure, column, figure_from_png, get, num, text_column
from pipeline.report.qa import QaParams, Reason
from pipeline.schema import STATUSES

JOINTS = tuple(f"joint_{k}" for k in range(1, 7))
RESIDUAL_STATUSES = ("accepted", "rmse_above_gate")  # frames whose camera position is plausible (x in range)


@dataclass(frozen=True)
class Finding:
    """A problem the report found itself; ``blocking`` ones are verdict reasons too."""

    reason: Reason
    blocking: bool = True


@dataclass
class Context:
    samples: pd.DataFrame
    summary: Mapping[str, Any]
    qa: QaParams
    recordings: list[str]  # sorted union of summary's and samples' recordings
    rec: np.ndarray  # samples' recording column, as str
    status: np.ndarray  # samples' status column, as str
    statuses: list[str]  # STATUSES, then any unknown status seen
    counts: pd.DataFrame  # recording x status frame counts (from samples)
    gate_mm: float | None
    findings: list[Finding] = field(default_factory=list)
    reasons: list[Reason] = field(default_factory=list)  # threshold checks (qa:) that failed
    figures: int = 0
    _trajectory_labels: dict[tuple[str, int], str] | None = None

    @property
    def recordings_with_frames(self) -> list[str]:
        totals = self.counts.sum(axis=1)
        return [name for name in self.recordings if totals.loc[name] > 0]

    def summary_recording(self, name: str) -> Mapping[str, Any]:
        entry = get(self.summary, "recordings", name)
        return entry if isinstance(entry, Mapping) else {}

    def figure(self, png: bytes, alt: str, caption: str = "") -> Figure:
        self.figures += 1
        return figure_from_png(png, alt, caption)

    def find(self, message: str, section: str, blocking: bool = True, **kw: str) -> None:
        self.findings.append(Finding(Reason(message, section=section, **kw), blocking))

    def time_s(self) -> np.ndarray:
        """Seconds since each recording's first frame (NaN without stamps)."""
        stamps = column(self.samples, "stamp_ns")
        if stamps is None:
            return np.full(len(self.samples), np.nan)
        raw = pd.to_numeric(self.samples["stamp_ns"], errors="coerce")
        first = raw.groupby(self.rec).transform("min")
        return ((raw - first).to_numpy(dtype=float, na_value=np.nan)) * 1e-9

    def trajectory_ids(self) -> np.ndarray | None:
        """trajectory_id per row as exact Python ints (None where missing): 63-bit hashes do not survive float64."""
        if "trajectory_id" not in self.samples.columns:
            return None
        ids = pd.to_numeric(self.samples["trajectory_id"], errors="coerce").astype("Int64")
        return np.array([None if pd.isna(v) else int(v) for v in ids], dtype=object)

    def trajectory_labels(self) -> dict[tuple[str, int], str]:
        """Short recording-local trajectory names ("T01", ...) in order of each trajectory's first frame."""
        if self._trajectory_labels is None:
            labels: dict[tuple[str, int], str] = {}
            ids = self.trajectory_ids()
            if ids is not None and "stamp_ns" in self.samples.columns and len(self.samples):
                frame = pd.DataFrame(
                    {
                        "rec": self.rec,
                        "tid": ids,
                        "stamp": pd.to_numeric(self.samples["stamp_ns"], errors="coerce").to_numpy(),
                    }
                ).dropna(subset=["tid"])
                firsts = frame.groupby(["rec", "tid"], sort=True)["stamp"].min().reset_index()
                firsts = firsts.sort_values(["rec", "stamp", "tid"], kind="stable")
                for rec, group in firsts.groupby("rec", sort=True):
                    width = max(2, len(str(len(group))))
                    for k, tid in enumerate(group["tid"].to_numpy(), start=1):
                        labels[(str(rec), int(tid))] = f"T{k:0{width}d}"
            self._trajectory_labels = labels
        return self._trajectory_labels


def build_context(samples: pd.DataFrame | None, summary: Mapping[str, Any] | None, qa: QaParams) -> Context:
    samples = samples if samples is not None else pd.DataFrame()
    summary = summary if isinstance(summary, Mapping) else {}
    n = len(samples)
    rec = text_column(samples, "recording", n)
    status = text_column(samples, "status", n)
    unknown = sorted(set(status.tolist()) - set(STATUSES))
    statuses = [*STATUSES, *unknown]
    summary_recs = get(summary, "recordings")
    names = set(summary_recs) if isinstance(summary_recs, Mapping) else set()
    recordings = sorted({str(r) for r in names} | set(rec.tolist()))
    counts = (
        pd.crosstab(pd.Series(rec, name="recording"), pd.Series(status, name="status"))
        .reindex(index=recordings, columns=statuses, fill_value=0)
        .astype(int)
    )
    allow_rmse = num(get(summary, "params", "gate", "allow_rmse"))
    ctx = Context(
        samples=samples,
        summary=summary,
        qa=qa,
        recordings=recordings,
        rec=rec,
        status=status,
        statuses=statuses,
        counts=counts,
        gate_mm=None if allow_rmse is None else allow_rmse * 1000.0,
    )
    if unknown:
        ctx.find(f"samples have unknown status values {unknown}", "status-counts")
    return ctx


__all__ = ["JOINTS", "RESIDUAL_STATUSES", "Context", "Finding", "build_context"]
