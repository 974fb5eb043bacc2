"""Grouping on numpy codes: factorize, first-seen uniques, grouped means and medians.

What the split, dwell, calibration and report code used pandas for (``pd.factorize``, ``pd.unique``,
``groupby(...).mean()`` / ``.median()``), with the same results to the bit: the grouped mean is pandas' own
algorithm (Kahan-compensated sums in row order, NaN skipped, NaN for a group without values), the median the
middle value (the mean of the two middle ones) of a group's sorted non-NaN values. tests/split/test_groups.py
holds them against pandas.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def unique_in_order(values: Any) -> np.ndarray:
    """The distinct values in order of first appearance (``pd.unique``; no missing values)."""
    values = np.asarray(values)
    if not len(values):
        return values[:0]
    _, first = np.unique(values, return_index=True)
    return values[np.sort(first)]


def factorize(values: Any, sort: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Codes (int64, one per row) and the distinct values, as ``pd.factorize``: in order of first appearance,
    or sorted (``sort``). No missing values (every row gets a code)."""
    values = np.asarray(values)
    if not len(values):
        return np.zeros(0, dtype=np.int64), values[:0]
    uniques, first, inverse = np.unique(values, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1).astype(np.int64)
    if sort:
        return inverse, uniques
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return rank[inverse], uniques[order]


def group_mean(values: np.ndarray, code: np.ndarray, n_groups: int) -> np.ndarray:
    """Per-group, per-column mean of ``values`` [N, K] skipping NaN (NaN where a group has none), summed as
    pandas' ``groupby(code).mean()`` sums: in row order, Kahan-compensated."""
    values = np.asarray(values, dtype=np.float64)
    code = np.asarray(code, dtype=np.int64)
    k = values.shape[1]
    total = np.zeros((n_groups, k))
    comp = np.zeros((n_groups, k))
    nobs = np.zeros((n_groups, k), dtype=np.int64)
    if len(code):
        order = np.argsort(code, kind="stable")  # each group's rows, in row order
        sorted_code = code[order]
        starts = np.flatnonzero(np.r_[True, sorted_code[1:] != sorted_code[:-1]])
        sizes = np.diff(np.r_[starts, len(order)])
        groups = sorted_code[starts]
        for step in range(int(sizes.max())):  # the step-th row of every group long enough, all at once
            has = sizes > step
            g = groups[has]
            val = values[order[starts[has] + step]]
            ok = ~np.isnan(val)
            with np.errstate(invalid="ignore"):  # inf - inf: NaN, set to 0 below
                y = val - comp[g]
                t = total[g] + y
                c = t - total[g] - y
            c = np.where(np.isnan(c), 0.0, c)  # an infinite value: keep the infinity, not NaN
            total[g] = np.where(ok, t, total[g])
            comp[g] = np.where(ok, c, comp[g])
            nobs[g] += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(nobs > 0, total / np.maximum(nobs, 1), np.nan)


def group_median(values: np.ndarray, code: np.ndarray, n_groups: int) -> np.ndarray:
    """Per-group, per-column median of ``values`` [N, K] skipping NaN (NaN for a group without values)."""
    values = np.asarray(values, dtype=np.float64)
    code = np.asarray(code, dtype=np.int64)
    out = np.full((n_groups, values.shape[1]), np.nan)
    for j in range(values.shape[1]):
        col = values[:, j]
        keep = ~np.isnan(col)
        v, c = col[keep], code[keep]
        if not len(v):
            continue
        order = np.lexsort((v, c))
        v, c = v[order], c[order]
        counts = np.bincount(c, minlength=n_groups)
        starts = np.r_[0, np.cumsum(counts)[:-1]]
        has = counts > 0
        lo = starts + (counts - 1) // 2
        hi = starts + counts // 2
        lo_v = v[np.where(has, lo, 0)]
        hi_v = v[np.where(has, hi, 0)]
        med = np.where(counts % 2 == 1, lo_v, (lo_v + hi_v) / 2)
        out[has, j] = med[has]
    return out
