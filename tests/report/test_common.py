"""pipeline.report.common: the report's number formatting (n/a for what is not a finite number, no "-0.0"),
numeric-cell detection, and figure sizes read from PNG and SVG bytes."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pandas as pd

from pipeline.report.common import (
    NA,
    Cell,
    column,
    figure_from_png,
    fixed,
    fmt,
    fmt_int,
    get,
    num,
    pct,
    plural,
    status_class,
    text_column,
)


def test_numbers_that_are_not_finite_are_not_available():
    assert [num(v) for v in (3, "2.5", np.float32(1.5), True, None, "abc", float("nan"), float("inf"))] == [
        3.0, 2.5, 1.5, None, None, None, None, None,
    ]  # fmt: skip
    assert fmt(0.01234, ".1f", 1000.0) == "12.3" and fmt(None) == NA and fmt(float("nan")) == NA
    assert fmt_int(41.9) == "41" and fmt_int("x") == NA
    assert fixed(-0.00004) == "0.0000" and fixed(-0.00006) == "-0.0001" and fixed(2.5, 1) == "2.5"
    assert pct(1, 3) == "33.3 %" and pct(1, 0) == NA
    assert plural(1, "frame") == "1 frame" and plural(2, "frame") == "2 frames" and plural(0, "is", "are") == "0 are"
    assert get({"a": {"b": {"c": 4}}}, "a", "b", "c") == 4
    assert get({"a": {"b": 4}}, "a", "b", "c") is None and get({"a": 1}, "x") is None


def test_columns_read_as_numbers_or_text_with_missing_values_marked():
    samples = pd.DataFrame({"rmse": pd.array([0.01, None, 0.03], dtype="Float64"), "split": ["train", None, "val"]})
    assert np.array_equal(column(samples, "rmse"), [0.01, np.nan, 0.03], equal_nan=True)
    assert column(samples, "nope") is None
    assert text_column(samples, "split", 3).tolist() == ["train", "(missing)", "val"]
    assert text_column(samples, "nope", 2, "-").tolist() == ["-", "-"]
    assert status_class("accepted") == "st-accepted" and status_class("<script>") == "st-unknown"


def test_numeric_cells_are_told_from_their_text():
    numeric = ["12", "-0.5", "1,234", "3.2e-05", "n/a", "12.5 %", "4.1 (median)", "2.0 ± 0.3", "6.41e-05 / 0.000123"]
    for text in numeric:
        assert Cell(text).is_numeric, text
    for text in ("session_a", "accepted", "x 12", ""):
        assert not Cell(text).is_numeric, text
    assert Cell("session_a", numeric=True).is_numeric


def test_figures_carry_the_size_of_their_png_or_svg():
    ok, png = cv2.imencode(".png", np.zeros((37, 53, 3), np.uint8))
    assert ok
    figure = figure_from_png(png.tobytes(), "alt text")
    assert (figure.width, figure.height) == (53, 37) and figure.src.startswith("data:image/png;base64,")
    assert base64.b64decode(figure.src.split(",", 1)[1]) == png.tobytes()
    svg = b'<svg xmlns="http://www.w3.org/2000/svg" width="700" height="260" viewBox="0 0 700 260"></svg>'
    figure = figure_from_png(svg, "chart")  # recognised by its bytes, whatever the mime type says
    assert (figure.width, figure.height) == (700, 260) and figure.src.startswith("data:image/svg+xml;base64,")
    assert (figure_from_png(b"GIF89a", "x").width, figure_from_png(b"GIF89a", "x").height) == (0, 0)
