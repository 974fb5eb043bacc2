"""Summary figures of a distribution, one helper for the summary, the report and evaluation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

SUMMARY_KEYS = ("mean", "median", "p95", "max")  # the figures evaluation and training report per metric


def stats(values: np.ndarray, scale: float = 1.0) -> dict[str, Any]:
    """n, median, p95, max and mean of the finite values (times ``scale``); ``{"n": 0}`` when none."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)] * scale
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def stats_of(values: np.ndarray, keys: Sequence[str], missing: Any = None) -> dict[str, Any]:
    """The figures of :func:`stats` named by ``keys``, in that order; ``missing`` for each when none is finite."""
    s = stats(values)
    return {k: s.get(k, missing) for k in keys}


def stats_mm(values_m: np.ndarray) -> dict[str, Any]:
    """:func:`stats` of metre values, in millimetres."""
    return stats(values_m, 1000.0)
