"""pipeline.gate.checks: the CONTRACT's status precedence and the seed's RMSE formula, against known cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.gate.checks import assign_status, rmse_m
from pipeline.io.tables import STATUSES


def test_status_follows_the_contract_precedence():
    # columns: led_found, depth_valid, joints_ok, x, rmse
    cases = [
        ((False, False, False, 2.0, np.nan), "led_not_found"),
        ((True, False, False, 2.0, np.nan), "depth_invalid"),
        ((True, True, False, 2.0, np.nan), "no_joint_state"),
        ((True, True, True, 2.0, 0.5), "x_out_of_range"),
        ((True, True, True, 0.5, 0.026), "rmse_above_gate"),
        ((True, True, True, 0.5, 0.025), "accepted"),
        ((True, True, True, 1.0, 0.001), "accepted"),
    ]
    cols = list(zip(*[c for c, _ in cases], strict=True))
    status = assign_status(
        np.array(cols[0]),
        np.array(cols[1]),
        np.array(cols[2]),
        np.array(cols[3]),
        np.array(cols[4]),
        x_range_m=1.0,
        allow_rmse_m=0.025,
    )
    assert status.tolist() == [s for _, s in cases]
    assert set(status) <= set(STATUSES)


def test_rmse_is_the_seed_formula():
    assert rmse_m(np.array([[0.0, 0, 0]]), np.array([[0.03, 0.0, 0.0]]))[0] == pytest.approx(0.03 / np.sqrt(3))
