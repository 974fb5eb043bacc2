"""pipeline/split/groups.py against pandas, which it replaces on the run path: the same codes, uniques, grouped
means and medians to the bit (the splits' regions and dwells.parquet's medians depend on the last bit)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.split.groups import factorize, group_mean, group_median, unique_in_order


def _pandas_grouped(values: np.ndarray, code: np.ndarray, how: str) -> np.ndarray:
    n_groups = int(code.max()) + 1
    out = np.full((n_groups, values.shape[1]), np.nan)
    grouped = getattr(pd.DataFrame(values).groupby(code, sort=True), how)()
    out[grouped.index.to_numpy()] = grouped.to_numpy()
    return out


@pytest.mark.parametrize("seed", range(40))
def test_grouped_means_and_medians_are_pandas_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    code = rng.integers(0, int(rng.integers(1, 40)), n)
    scale, offset = rng.choice([1e-3, 1.0, 1e6]), rng.choice([0.0, 0.3, 1e3])
    values = rng.normal(size=(n, 3)) * scale + offset
    values[rng.random((n, 3)) < 0.1] = np.nan  # NaN is skipped; a group of NaN only is NaN
    if seed % 5 == 0:
        values[code == code[0]] = np.nan
    n_groups = int(code.max()) + 1
    for how, ours in (("mean", group_mean), ("median", group_median)):
        expected = _pandas_grouped(values, code, how)
        got = ours(values, code, n_groups)
        assert np.array_equal(np.isnan(got), np.isnan(expected)) and np.array_equal(
            got[~np.isnan(got)].view(np.int64), expected[~np.isnan(expected)].view(np.int64)
        ), how


def test_an_infinite_value_keeps_the_mean_infinite_as_pandas_does():
    values = np.array([[1.0], [np.inf], [2.0], [3.0]])
    code = np.array([0, 0, 0, 1])
    np.testing.assert_array_equal(group_mean(values, code, 2), _pandas_grouped(values, code, "mean"))


@pytest.mark.parametrize("seed", range(10))
def test_factorize_and_unique_are_pandas(seed):
    rng = np.random.default_rng(seed)
    text = rng.integers(0, 20, int(rng.integers(1, 500))).astype(str).astype(object)
    ints = rng.integers(-(2**62), 2**62, len(text)) // rng.choice([1, 2**58], len(text))
    for values in (text, ints):
        for sort in (False, True):
            codes, uniques = factorize(values, sort=sort)
            pd_codes, pd_uniques = pd.factorize(values, sort=sort)
            np.testing.assert_array_equal(codes, pd_codes)
            assert list(uniques) == list(pd_uniques)
        assert list(unique_in_order(values)) == list(pd.unique(values))
    assert len(factorize(np.array([], dtype=object))[0]) == 0 and len(unique_in_order(np.array([]))) == 0
