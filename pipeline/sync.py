"""Synchronisation by header stamps: joints interpolated at each image stamp, stamp-quality figures.

The online node paired the latest joint message with the latest camera point. Here every color frame gets
the joint positions linearly interpolated at its own header stamp from the joint samples on either side
(by header stamp, not log time: images arrive tens of ms late, so log order is not sense order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.geometry import FloatArray

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class StampOrder:
    """A stream's samples sorted by header stamp, with what had to be repaired to get there."""

    order: IntArray  # indices into the original (log-order) arrays, sorted by stamp, duplicates removed
    duplicates: int  # samples dropped because an earlier sample had the same stamp
    backward: int  # samples whose stamp went backwards relative to the previous one in log order
    zero: int  # samples with a zero (unset) stamp, dropped


def order_by_stamp(stamps_ns: NDArray[np.int64]) -> StampOrder:
    """Sort a stream by header stamp; drop zero stamps and duplicate stamps (first in log order wins)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    backward = int(np.count_nonzero(np.diff(stamps) < 0)) if stamps.size > 1 else 0
    nonzero = np.flatnonzero(stamps > 0)
    zero = int(stamps.size - nonzero.size)
    # stable sort keeps log order among equal stamps, so np.unique's first index is the earliest logged
    sorted_idx = nonzero[np.argsort(stamps[nonzero], kind="stable")]
    _, first = np.unique(stamps[sorted_idx], return_index=True)
    order = sorted_idx[first]
    return StampOrder(order=order, duplicates=int(sorted_idx.size - order.size), backward=backward, zero=zero)


def interpolate_joints(
    joint_stamps_ns: NDArray[np.int64],
    joint_positions: FloatArray,
    query_stamps_ns: NDArray[np.int64],
    max_gap_s: float,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Joint positions [N, J] linearly interpolated at query stamps.

    ``joint_stamps_ns`` must be strictly increasing (see :func:`order_by_stamp`). Returns
    ``(positions, gap_s, ok)``: ``gap_s`` is the larger of the distances to the samples before and after the
    query (inf where there is none on one side); ``ok`` is False where that exceeds ``max_gap_s``, and those
    rows are NaN. A query exactly on a sample uses that sample (gap 0 on that side).
    """
    t = np.asarray(joint_stamps_ns, dtype=np.int64)
    q = np.asarray(query_stamps_ns, dtype=np.int64)
    pos = np.asarray(joint_positions, dtype=np.float64)
    n_q = q.size
    out = np.full((n_q, pos.shape[1] if pos.ndim == 2 else 0), np.nan)
    gap = np.full(n_q, np.inf)
    if t.size == 0 or n_q == 0:
        return out, gap, np.zeros(n_q, dtype=bool)
    hi = np.searchsorted(t, q, side="left")  # first sample with stamp >= query
    exact = (hi < t.size) & (t[np.minimum(hi, t.size - 1)] == q)
    lo = np.where(exact, hi, hi - 1)
    hi = np.where(exact, hi, hi)
    has_lo = lo >= 0
    has_hi = hi < t.size
    both = has_lo & has_hi
    lo_c = np.clip(lo, 0, t.size - 1)
    hi_c = np.clip(hi, 0, t.size - 1)
    # int64 differences first, then seconds: keeps full ns precision for stamps ~1.7e18
    before_ns = (q - t[lo_c]).astype(np.float64)
    after_ns = (t[hi_c] - q).astype(np.float64)
    gap = np.where(both, np.maximum(before_ns, after_ns) * 1e-9, np.inf)
    ok = both & (gap <= max_gap_s)
    span = before_ns + after_ns
    w = np.divide(before_ns, span, out=np.zeros_like(span), where=span > 0)
    interp = pos[lo_c] + (pos[hi_c] - pos[lo_c]) * w[:, None]
    out[ok] = interp[ok]
    return out, gap, ok


def nearest_joints(
    joint_stamps_ns: NDArray[np.int64], joint_positions: FloatArray, query_stamps_ns: NDArray[np.int64]
) -> FloatArray:
    """Nearest-sample pairing (what a naive script does); kept as the baseline the tests compare against."""
    t = np.asarray(joint_stamps_ns, dtype=np.int64)
    q = np.asarray(query_stamps_ns, dtype=np.int64)
    hi = np.clip(np.searchsorted(t, q), 1, t.size - 1)
    lo = hi - 1
    pick = np.where(np.abs(q - t[lo]) <= np.abs(t[hi] - q), lo, hi)
    return np.asarray(joint_positions, dtype=np.float64)[pick]


def latency_figures(stamps_ns: NDArray[np.int64], log_ns: NDArray[np.int64], bins: int = 20) -> dict:
    """Log time minus header stamp (ms): median, p95, max and a histogram, for the QA summary."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    logs = np.asarray(log_ns, dtype=np.int64)
    valid = stamps > 0
    if not np.any(valid):
        return {"n": 0}
    lat_ms = (logs[valid] - stamps[valid]).astype(np.float64) * 1e-6
    counts, edges = np.histogram(lat_ms, bins=bins)
    return {
        "n": int(lat_ms.size),
        "median": float(np.median(lat_ms)),
        "p95": float(np.percentile(lat_ms, 95)),
        "max": float(lat_ms.max()),
        "min": float(lat_ms.min()),
        "hist": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
    }


def stamp_gaps(stamps_sorted_ns: NDArray[np.int64], factor: float = 5.0) -> tuple[int, float]:
    """(number of gaps longer than ``factor`` x the median period, longest gap in s)."""
    s = np.asarray(stamps_sorted_ns, dtype=np.int64)
    if s.size < 3:
        return 0, 0.0
    d = np.diff(s).astype(np.float64) * 1e-9
    med = float(np.median(d))
    return int(np.count_nonzero(d > factor * med)) if med > 0 else 0, float(d.max())
