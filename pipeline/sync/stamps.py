"""Synchronisation by header stamps: joints interpolated at each image stamp, stamp-quality figures.

The online node paired the latest joint message with the latest camera point. Here every color frame gets
the joint positions at its own header stamp from the joint samples around it (by header stamp, not log
time: images arrive tens of ms late, so log order is not sense order). Two methods (params ``sync.method``):

- ``linear``: the two samples either side, linearly interpolated; it sits at the encoder noise floor
  (with 0.5 mrad Gaussian noise at 50 Hz, p99 of the worst joint ~1.4e-3 rad).
- ``local_quadratic``: a least-squares quadratic in time through the ``LOCAL_HALF_WINDOW`` samples on
  each side (10 at 50 Hz: +-100 ms), evaluated at the stamp; it averages the noise down (0.48x a single
  sample's at the window's centre against linear's 0.71-1x) and follows the curvature that a straight
  line through more samples would miss. It falls back to linear where its window does not hold: too few
  samples on a side, a spacing in the window over ``LOCAL_MAX_SPACING`` x the median period (a gap), or a
  fit residual that says the motion is not smooth over the window (a dwell/move transition with a kink).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.geometry.transforms import FloatArray
from pipeline.stats import stats_of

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


SYNC_METHODS = ("linear", "local_quadratic")
# Samples on each side of the stamp in the local fit.
LOCAL_HALF_WINDOW = 5
# A spacing inside the window larger than this times the median sample period is a gap: linear there.
LOCAL_MAX_SPACING = 1.8
# A fit whose residual RMS exceeds this times the recording's noise level is not smooth: linear there.
LOCAL_MAX_RESIDUAL = 3.0


def interpolate_joints(
    joint_stamps_ns: NDArray[np.int64],
    joint_positions: FloatArray,
    query_stamps_ns: NDArray[np.int64],
    max_gap_s: float,
    *,
    method: str = "linear",
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Joint positions [N, J] at query stamps, by ``method`` (``linear`` | ``local_quadratic``, see the
    module docstring); ``gap_s`` and ``ok`` are the same for both (from the two samples either side).
    """
    if method not in SYNC_METHODS:
        raise ValueError(f"sync.method must be one of {', '.join(SYNC_METHODS)}, got {method!r}")
    linear, gap, ok = _linear_joints(joint_stamps_ns, joint_positions, query_stamps_ns, max_gap_s)
    if method == "linear" or not ok.any():
        return linear, gap, ok
    local, fitted = _local_quadratic(joint_stamps_ns, joint_positions, query_stamps_ns)
    use = ok & fitted
    linear[use] = local[use]
    return linear, gap, ok


def _linear_joints(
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


def _local_quadratic(
    joint_stamps_ns: NDArray[np.int64], joint_positions: FloatArray, query_stamps_ns: NDArray[np.int64]
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Local quadratic fit at each query; ``fitted`` False where it falls back (see the module docstring).

    Vectorised over queries: each gets the ``2 * LOCAL_HALF_WINDOW`` samples around it, times relative to
    the query (int64 ns differences, then seconds), and the intercept of the least-squares quadratic.
    """
    t = np.asarray(joint_stamps_ns, dtype=np.int64)
    q = np.asarray(query_stamps_ns, dtype=np.int64)
    pos = np.asarray(joint_positions, dtype=np.float64)
    half = LOCAL_HALF_WINDOW
    n_q = q.size
    out = np.full((n_q, pos.shape[1]), np.nan)
    if t.size < 2 * half + 1:
        return out, np.zeros(n_q, dtype=bool)
    period = float(np.median(np.diff(t))) * 1e-9
    lo = np.searchsorted(t, q, side="right") - 1  # last sample at or before the query
    first = lo - half + 1
    inside = (first >= 0) & (lo + half < t.size)
    first_c = np.clip(first, 0, t.size - 2 * half)
    idx = first_c[:, None] + np.arange(2 * half)[None, :]  # [N, 2h]
    dt = (t[idx] - q[:, None]).astype(np.float64) * 1e-9 / period  # in sample periods: well conditioned
    spacing_ok = np.all(np.diff(dt, axis=1) <= LOCAL_MAX_SPACING, axis=1)
    design = np.stack([np.ones_like(dt), dt, dt * dt], axis=2)  # [N, 2h, 3]
    normal = np.einsum("nki,nkj->nij", design, design)
    values = pos[idx]  # [N, 2h, J]
    rhs = np.einsum("nki,nkj->nij", design, values)
    coef = np.linalg.solve(normal, rhs)  # [N, 3, J]
    residual = values - np.einsum("nki,nij->nkj", design, coef)
    rms = np.sqrt((residual**2).mean(axis=1))  # [N, J]
    # The recording's noise level per joint: second differences of the samples (robust to motion).
    second = np.diff(pos, n=2, axis=0)
    noise = 1.4826 * np.median(np.abs(second - np.median(second, axis=0)), axis=0) / np.sqrt(6.0)
    # Quantised encoders read constant through dwells (noise 0 there): the step's own rounding is the floor.
    step = np.abs(np.diff(pos, axis=0))
    step = np.where(step > 1e-12, step, np.inf).min(axis=0)
    noise = np.maximum(noise, np.where(np.isfinite(step), step, 0.0) / np.sqrt(12.0))
    smooth = np.all(rms <= LOCAL_MAX_RESIDUAL * np.maximum(noise, 1e-9)[None, :] + 1e-12, axis=1)
    fitted = inside & spacing_ok & smooth
    out[fitted] = coef[fitted, 0, :]
    return out, fitted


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
        **stats_of(lat_ms, ("n", "median", "p95", "max")),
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


class DepthPairer:
    """Pairs color frames with depth frames by header stamp, in one pass in log-time order, in bounded memory.

    A color frame takes the depth frame with its own stamp as soon as both are seen; one still unpaired after
    ``window_ns`` of log time takes the nearest depth stamp within ``tolerance_ns`` (else it stays without
    depth). At most ``max_pending`` depth frames are held. ``on_pair(color_index, depth, depth_stamp_ns)`` is
    called once per paired color frame with whatever :meth:`add_depth` was given.
    """

    def __init__(
        self,
        tolerance_ns: int,
        window_ns: int,
        on_pair: Callable[[int, Any, int], None],
        max_pending: int = 64,
    ) -> None:
        self.tolerance_ns = tolerance_ns
        self.window_ns = window_ns
        self.on_pair = on_pair
        self.max_pending = max_pending
        self.pending_color: dict[int, list[int]] = {}
        self.color_log: dict[int, int] = {}
        self.depth: dict[int, tuple[Any, int]] = {}
        # While frames arrive in log-time order (a reader's), the oldest pending color frame and the oldest
        # held depth frame are the first of their dicts, so :meth:`expire` looks at those alone instead of
        # scanning everything held after every message; one frame out of order turns that off for good.
        self._in_log_order = True
        self._last_log_ns = -(2**63)

    def _note_log(self, log_ns: int) -> None:
        if log_ns < self._last_log_ns:
            self._in_log_order = False
        self._last_log_ns = log_ns

    def add_color(self, idx: int, stamp: int, log_ns: int) -> None:
        self._note_log(log_ns)
        if stamp in self.depth:
            self.on_pair(idx, self.depth[stamp][0], stamp)
        else:
            self.pending_color.setdefault(stamp, []).append(idx)
            self.color_log[idx] = log_ns

    def add_depth(self, stamp: int, depth: Any, log_ns: int) -> None:
        self._note_log(log_ns)
        if stamp in self.depth:  # a repeated stamp keeps its first place in the dict, with a newer log time
            self._in_log_order = False
        self.depth[stamp] = (depth, log_ns)
        if len(self.depth) > self.max_pending:
            self.depth.pop(next(iter(self.depth)))
        for idx in self.pending_color.pop(stamp, []):
            self.color_log.pop(idx, None)
            self.on_pair(idx, depth, stamp)

    def expire(self, now_log_ns: int, final: bool = False) -> None:
        """Pair (with the nearest stamp) the color frames that waited long enough; drop old depth frames."""
        cutoff = now_log_ns - self.window_ns
        if not final and self._in_log_order and not self._anything_before(cutoff):
            return
        for stamp in [s for s, idxs in self.pending_color.items() if final or self.color_log[idxs[0]] < cutoff]:
            idxs = self.pending_color.pop(stamp)
            near = self._nearest_depth(stamp)
            for idx in idxs:
                self.color_log.pop(idx, None)
                if near is not None:
                    self.on_pair(idx, self.depth[near][0], near)
        for stamp in [s for s, (_, log) in self.depth.items() if log < cutoff]:
            del self.depth[stamp]

    def _anything_before(self, cutoff: int) -> bool:
        """Whether a pending color frame or a held depth frame arrived before ``cutoff`` (log time), from the
        first of each dict (valid while frames arrive in log-time order)."""
        for idxs in self.pending_color.values():
            if self.color_log[idxs[0]] < cutoff:
                return True
            break
        for _, log in self.depth.values():
            return log < cutoff
        return False

    def _nearest_depth(self, stamp: int) -> int | None:
        if not self.depth:
            return None
        keys = np.fromiter(self.depth.keys(), dtype=np.int64)
        best = int(keys[np.argmin(np.abs(keys - stamp))])
        return best if abs(best - stamp) <= self.tolerance_ns else None
