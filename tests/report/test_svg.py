"""The report's SVG drawing: round ticks inside the limits, axes that hold degenerate ranges."""

from __future__ import annotations

import numpy as np
import pytest


def test_ticks_are_round_numbers_inside_the_limits() -> None:
    from pipeline.report.svg import nice_ticks, tick_labels

    for lo, hi in ((0.0, 112.0), (-0.61, 0.58), (3.2e-3, 4.1e-3), (-50.0, 50.0), (0.0, 1.0)):
        ticks = nice_ticks(lo, hi)
        assert 2 <= ticks.size <= 7 and ticks.min() >= lo - 1e-12 and ticks.max() <= hi + 1e-12
        step = np.diff(ticks)
        assert np.allclose(step, step[0])
        mantissa = step[0] / 10 ** np.floor(np.log10(step[0]))
        assert any(np.isclose(mantissa, m) for m in (1.0, 2.0, 2.5, 5.0))
        labels = tick_labels(ticks)
        assert len({len(s.split(".")[-1]) if "." in s else 0 for s in labels}) == 1  # the same decimals
        assert [float(s.replace("\u2212", "-")) for s in labels] == pytest.approx(ticks.tolist())
    assert tick_labels(np.array([-0.5, 0.0, 0.5])) == ["\u22120.5", "0.0", "0.5"]


@pytest.mark.parametrize("equal", [False, True])
def test_axes_over_one_point_or_a_few_ulps_draw_it_inside_the_frame(equal):
    from pipeline.report.svg import Canvas, padded

    lo = 0.2863308558605089
    for hi in (lo, np.nextafter(lo, 1.0), lo + 4e-17):
        xlim, ylim = padded(lo, float(hi)), padded(0.1495158057923605, 0.1495158057923606)
        assert xlim[1] - xlim[0] >= 0.05 and ylim[1] - ylim[0] >= 0.05
        ax = Canvas(700, 1).axes((10.0, 10.0, 200.0, 100.0), xlim, ylim, equal=equal)
        px, py = float(ax.x(lo)), float(ax.y(0.1495158057923605))
        assert 10.0 < px < 210.0 and 10.0 < py < 110.0
