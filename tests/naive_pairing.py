"""Nearest-sample joint pairing, what a naive script does: the baseline the sync tests show interpolation beats."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def nearest_joints(
    joint_stamps_ns: NDArray[np.int64], joint_positions: NDArray[np.float64], query_stamps_ns: NDArray[np.int64]
) -> NDArray[np.float64]:
    """The joint sample nearest in stamp to each query stamp (the earlier one on a tie)."""
    t = np.asarray(joint_stamps_ns, dtype=np.int64)
    q = np.asarray(query_stamps_ns, dtype=np.int64)
    hi = np.clip(np.searchsorted(t, q), 1, t.size - 1)
    lo = hi - 1
    pick = np.where(np.abs(q - t[lo]) <= np.abs(t[hi] - q), lo, hi)
    return np.asarray(joint_positions, dtype=np.float64)[pick]
