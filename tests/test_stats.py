"""pipeline.stats: the one summary of a distribution (n, median, p95, max, mean of the finite values)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.stats import SUMMARY_KEYS, stats, stats_mm, stats_of


def test_stats_summarise_only_the_finite_values():
    values = np.array([np.nan, 4.0, 1.0, np.inf, 3.0, 2.0, -np.inf])
    assert stats(values) == pytest.approx({"n": 4, "median": 2.5, "p95": 3.85, "max": 4.0, "mean": 2.5}, abs=1e-12)


def test_stats_of_nothing_finite_is_n_zero():
    assert stats(np.array([np.nan, np.inf])) == {"n": 0}
    assert stats(np.array([])) == {"n": 0}


def test_stats_mm_scales_metres_to_millimetres():
    s = stats_mm(np.array([0.001, 0.002, 0.003]))
    assert s["n"] == 3 and math.isclose(s["median"], 2.0) and math.isclose(s["max"], 3.0)


def test_stats_of_names_the_figures_in_the_order_asked_and_fills_missing_ones():
    picked = stats_of(np.arange(1.0, 21.0), SUMMARY_KEYS)
    assert list(picked) == ["mean", "median", "p95", "max"]
    assert picked == pytest.approx({"mean": 10.5, "median": 10.5, "p95": 19.05, "max": 20.0}, abs=1e-12)
    assert stats_of(np.array([np.nan]), ("n", "median")) == {"n": 0, "median": None}
    empty = stats_of(np.array([]), SUMMARY_KEYS, missing=float("nan"))
    assert list(empty) == list(SUMMARY_KEYS) and all(math.isnan(v) for v in empty.values())
