"""What every section reads: the samples as arrays, the summary, the per-recording counts and the QA thresholds.

Frame-level numbers come from ``samples`` (samples.parquet), the single source of truth; the summary supplies
what only the readers saw (inventory, sync, camera, errors, problems, parameters).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.io.frame import Frame, as_frame, isnull
from pipeline.io.summary import BatchSummary, RecordingSummary, as_summary
from pipeline.io.tables import STATUSES
from pipeline.params import NOMINAL_ALLOW_RMSE_M
from pipeline.report.common import Figure, column, figure_from_png, num, text_column
from pipeline.report.qa import QaParams
from pipeline.split.groups import factorize

RESIDUAL_STATUSES = ("accepted", "rmse_above_gate")  # frames whose camera position is plausible (x in range)


@dataclass(frozen=True)
class Counts:
    """Frame counts per recording (rows, ``index``) and status (columns, ``columns``): ``matrix`` [R, S]."""

    index: list[str]
    columns: list[str]
    matrix: np.ndarray

    def row(self, name: str) -> dict[str, int]:
        """``{status: frames}`` of recording ``name``."""
        values = self.matrix[self.index.index(name)]
        return dict(zip(self.columns, (int(v) for v in values), strict=True))

    def total(self, name: str) -> int:
        return int(self.matrix[self.index.index(name)].sum())

    def by_status(self) -> dict[str, int]:
        """Frames per status over every recording."""
        return dict(zip(self.columns, (int(v) for v in self.matrix.sum(axis=0)), strict=True))


@dataclass
class Context:
    samples: Frame
    summary: BatchSummary  # empty when none was given (see has_summary)
    qa: QaParams
    recordings: list[str]  # sorted union of summary's and samples' recordings
    rec: np.ndarray  # samples' recording column, as str
    status: np.ndarray  # samples' status column, as str
    statuses: list[str]  # STATUSES, then any unknown status seen
    counts: Counts  # recording x status frame counts (from samples)
    gate_mm: float | None
    has_summary: bool = True
    figures: int = 0
    _trajectory_labels: dict[tuple[str, int], str] | None = None
    _time_s: np.ndarray | None = None
    _trajectory_codes: tuple[np.ndarray, np.ndarray] | None = None
    _trajectory_groups: TrajectoryGroups | None = None

    @property
    def recordings_with_frames(self) -> list[str]:
        return [name for name in self.recordings if self.counts.total(name) > 0]

    def summary_recording(self, name: str) -> RecordingSummary:
        """The summary's entry of ``name`` (an empty one when it lacks it: every field reads None)."""
        return self.summary.recording(name)

    def figure(self, image: bytes, alt: str, caption: str = "") -> Figure:
        """A numbered figure from a chart's SVG (or PNG) bytes."""
        self.figures += 1
        return figure_from_png(image, alt, caption)

    def time_s(self) -> np.ndarray:
        """Seconds since each recording's first frame (NaN without stamps); computed once."""
        if self._time_s is None:
            self._time_s = _seconds_since_first(self.samples, self.rec)
        return self._time_s

    def trajectory_codes(self) -> tuple[np.ndarray, np.ndarray] | None:
        """trajectory_id per row as exact int64 (63-bit hashes do not survive float64) and whether it is present;
        None without the column."""
        if "trajectory_id" not in self.samples.columns:
            return None
        if self._trajectory_codes is None:
            self._trajectory_codes = _exact_ints(self.samples["trajectory_id"])
        return self._trajectory_codes

    def trajectory_groups(self) -> TrajectoryGroups | None:
        """Rows with a trajectory_id grouped by (recording, trajectory_id), both sorted; computed once."""
        codes = self.trajectory_codes()
        if codes is None:
            return None
        if self._trajectory_groups is None:
            values, present = codes
            rows = np.flatnonzero(present)
            rec_codes, rec_names = factorize(self.rec[rows], sort=True)
            order = np.lexsort((values[rows], rec_codes))
            rows, rec_sorted, tid_sorted = rows[order], rec_codes[order], values[rows][order]
            change = np.r_[True, (rec_sorted[1:] != rec_sorted[:-1]) | (tid_sorted[1:] != tid_sorted[:-1])]
            starts = np.flatnonzero(change) if rows.size else np.zeros(0, np.int64)
            self._trajectory_groups = TrajectoryGroups(
                rows=rows,
                starts=starts,
                ends=np.r_[starts[1:], rows.size].astype(np.int64),
                rec=np.asarray(rec_names, dtype=object)[rec_sorted[starts]],
                tid=tid_sorted[starts],
            )
        return self._trajectory_groups

    def trajectory_of_rows(self) -> np.ndarray | None:
        """Per sample row, its trajectory's index in :meth:`trajectory_groups` (-1: no trajectory_id)."""
        groups = self.trajectory_groups()
        if groups is None:
            return None
        out = np.full(len(self.samples), -1, dtype=np.int64)
        out[groups.rows] = np.repeat(np.arange(groups.starts.size), groups.ends - groups.starts)
        return out

    def trajectory_labels(self) -> dict[tuple[str, int], str]:
        """Short recording-local trajectory names ("T01", ...) in order of each trajectory's first frame."""
        if self._trajectory_labels is None:
            labels: dict[tuple[str, int], str] = {}
            groups = self.trajectory_groups()
            stamps = column(self.samples, "stamp_ns")
            if groups is not None and stamps is not None and groups.starts.size:
                first = np.fmin.reduceat(stamps[groups.rows], groups.starts)
                first = np.where(np.isnan(first), np.inf, first)  # no stamp: last, as pandas sorts NaN
                rec_rank = np.unique(groups.rec, return_inverse=True)[1]
                order = np.lexsort((groups.tid, first, rec_rank))
                recs, tids = groups.rec[order], groups.tid[order]
                totals = dict(zip(*np.unique(recs.astype(str), return_counts=True), strict=True))
                seen: dict[str, int] = {}
                for rec, tid in zip(recs.tolist(), tids.tolist(), strict=True):
                    k = seen[rec] = seen.get(rec, 0) + 1
                    width = max(2, len(str(int(totals[rec]))))
                    labels[(str(rec), int(tid))] = f"T{k:0{width}d}"
            self._trajectory_labels = labels
        return self._trajectory_labels


@dataclass(frozen=True)
class TrajectoryGroups:
    """``rows[starts[g]:ends[g]]`` are the sample rows of trajectory ``g`` = (``rec[g]``, ``tid[g]``)."""

    rows: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    rec: np.ndarray  # str per group
    tid: np.ndarray  # int64 per group


def _exact_ints(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A column's whole numbers as exact int64 (0 where missing or not a number) and where they are present."""
    if isinstance(values, np.ma.MaskedArray) or np.asarray(values).dtype.kind in "iu":
        present = ~isnull(values)
        return np.asarray(np.ma.getdata(values), dtype=np.int64) * present, present
    from pipeline.report.common import numeric

    number = numeric(values)
    present = np.isfinite(number) & (number == np.trunc(number))
    return np.where(present, number, 0).astype(np.int64), present


def _seconds_since_first(samples: Frame, rec: np.ndarray) -> np.ndarray:
    """stamp_ns minus its recording's smallest stamp, in seconds; integer arithmetic where the stamps are
    integers (nanosecond stamps near 1.7e18 do not survive float64)."""
    n = len(samples)
    if "stamp_ns" not in samples.columns or not n:
        return np.full(n, np.nan)
    raw = samples["stamp_ns"]
    integer = isinstance(raw, np.ma.MaskedArray) or np.asarray(raw).dtype.kind in "iu"
    codes, uniques = factorize(rec)
    out = np.full(n, np.nan)
    if integer:
        values, present = _exact_ints(raw)
        missing = ~present
    else:
        from pipeline.report.common import numeric

        number = numeric(raw)
        missing = np.isnan(number)
    if missing.all():
        return out
    if integer:
        first = np.full(len(uniques), np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(first, codes[~missing], values[~missing])
        out[~missing] = (values[~missing] - first[codes[~missing]]).astype(np.float64) * 1e-9
    else:
        values = number
        first = np.full(len(uniques), np.inf)
        np.fmin.at(first, codes[~missing], values[~missing])
        out[~missing] = (values[~missing] - first[codes[~missing]]) * 1e-9
    return out


def build_context(samples: Any, summary: BatchSummary | Mapping[str, Any] | None, qa: QaParams) -> Context:
    """``summary`` as records or as its JSON form (read tolerantly: what it lacks reads None)."""
    samples = as_frame(samples) if samples is not None else Frame()
    typed = as_summary(summary if isinstance(summary, BatchSummary | Mapping) else None)
    n = len(samples)
    rec = text_column(samples, "recording", n)
    status = text_column(samples, "status", n)
    unknown = sorted(set(status.tolist()) - set(STATUSES))
    statuses = [*STATUSES, *unknown]
    names = set(typed.recordings or {}) if typed is not None else set()
    recordings = sorted({str(r) for r in names} | set(rec.tolist()))
    row_of = {name: i for i, name in enumerate(recordings)}
    col_of = {name: j for j, name in enumerate(statuses)}
    table = np.zeros((len(recordings), len(statuses)), dtype=np.int64)
    if n:
        np.add.at(table, ([row_of[r] for r in rec.tolist()], [col_of[s] for s in status.tolist()]), 1)
    counts = Counts(index=list(recordings), columns=list(statuses), matrix=table)
    allow_rmse = num(typed.param("gate", "allow_rmse")) if typed is not None else None
    if typed is not None:  # what the gate used (auto, or a number bounded by the residuals), where it says
        applied = [r.calibration_applied for r in (typed.recordings or {}).values() if r.calibration_applied]
        used = [num(a.gate_allow_rmse_m) for a in applied if num(a.gate_allow_rmse_m) is not None]
        if used:
            allow_rmse = used[0]
        elif allow_rmse is None and typed.param("gate", "allow_rmse") == "auto":
            allow_rmse = NOMINAL_ALLOW_RMSE_M
    ctx = Context(
        samples=samples,
        summary=typed if typed is not None else BatchSummary(),
        qa=qa,
        recordings=recordings,
        rec=rec,
        status=status,
        statuses=statuses,
        counts=counts,
        gate_mm=None if allow_rmse is None else allow_rmse * 1000.0,
        has_summary=typed is not None,
    )
    return ctx


__all__ = ["RESIDUAL_STATUSES", "Context", "TrajectoryGroups", "build_context"]
