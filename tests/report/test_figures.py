"""The report's charts: the workspace scatter's point cap."""

from __future__ import annotations

from xml.etree import ElementTree

import numpy as np
from report_fakes import svg_dots, svg_texts


def test_scatter_points_beyond_the_cap_are_an_even_deterministic_selection() -> None:
    from pipeline.report.figures import MAX_POINTS, STATUS_COLOURS, workspace_svg

    rng = np.random.default_rng(3)
    n = MAX_POINTS * 3 + 7
    xyz = rng.normal(0.3, 0.1, (n, 3))
    accepted = np.ones(n, dtype=bool)
    split = np.full(n, "train", dtype=object)
    svg = workspace_svg(xyz, accepted, split)
    root = ElementTree.fromstring(svg)
    assert svg_dots(root, STATUS_COLOURS["accepted"]) == 3 * MAX_POINTS
    assert f"accepted ({n})" in svg_texts(root)  # the legend counts every point
    assert workspace_svg(xyz, accepted, split) == svg
