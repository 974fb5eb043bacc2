"""The dataset QA report: content equals the inputs, degrades gracefully, is deterministic, escaped, renders."""

from __future__ import annotations

import base64
import functools
import hashlib
import html
import importlib.resources
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import cv2
import numpy as np
import pandas as pd
import pytest
from report_fakes import (
    CAMERA,
    ROOT,
    SVG_NS,
    THUMB_SCALE,
    TRAJECTORY_BASE,
    fake_crops,
    fake_evidence,
    fake_samples,
    fake_summary,
    svg_dots,
    svg_texts,
)

from pipeline.io.tables import STATUSES
from pipeline.records import FrameEvidence
from pipeline.report import (
    CONTACT_SHEET_PER_STATUS,
    NOT_AVAILABLE,
    SECTIONS,
    QaParams,
    build_report,
    select_contact_sheet_frames,
    world_to_pixels,
    write_report,
)

CHROMIUM = Path("/usr/bin/chromium")


CALIBRATION = {
    "format_version": 1,
    "world_to_camera_link": {"xyz": [0.0, 0.02, 0.43], "rpy": [0.0, 0.52, 0.0]},
    "camera_time_offset_s": {"session_a": 0.021},
    "parameters": [
        {"name": "camera.x", "nominal": 0.0, "value": 0.0031, "std": 0.0002, "treatment": "fitted", "unit": "m"},
        {"name": "joint_2.offset", "nominal": 0.0, "value": -0.004, "std": 0.001, "treatment": "fitted", "unit": "rad"},
        {"name": "joint_1.d", "nominal": 0.12, "value": 0.12, "std": None, "treatment": "fixed", "unit": "m"},
    ],
    "fitted": {
        "before": {
            "frames": 800,
            "per_axis_mm": {a: {"mean": m, "std": 3.0} for a, m in zip("xyz", (31.0, 1.0, -15.0), strict=True)},
            "gate_rmse_mm": {"median": 20.1},
        },
        "after": {
            "frames": 800,
            "per_axis_mm": {a: {"mean": 0.1, "std": 1.1} for a in "xyz"},
            "gate_rmse_mm": {"median": 1.4},
        },
    },
    "holdout": {
        "before": {
            "frames": 90,
            "per_axis_mm": {a: {"mean": m, "std": 3.2} for a, m in zip("xyz", (30.0, 2.0, -14.0), strict=True)},
            "gate_rmse_mm": {"median": 19.7},
        },
        "after": {
            "frames": 90,
            "per_axis_mm": {a: {"mean": 0.3, "std": 1.3} for a in "xyz"},
            "gate_rmse_mm": {"median": 1.6},
        },
    },
    "time_offset_curves": {
        "session_a": {
            "offsets_s": [-0.02, 0.0, 0.02, 0.04],
            "cost": [3, 2, 1, 2],
            "inlier_rmse_mm": [4.0, 3.0, 1.5, 2.8],
        }
    },
}

METRICS = {  # evaluate.py's layout, plus a metric against the camera positions
    "label_source": "fk",
    "fk": {
        "train": {
            "rows": 900,
            "position_error_mm": {"mean": 1.1, "median": 0.9, "p95": 2.5, "max": 6.0},
            "orientation_error_deg": {"mean": 0.2, "median": 0.15, "p95": 0.5, "max": 1.0},
            "seed_mae": 0.01,
        },
        "val": {
            "rows": 100,
            "position_error_mm": {"mean": 1.3, "median": 1.0, "p95": 2.9, "max": 5.0},
            "orientation_error_deg": {"mean": 0.2, "median": 0.16, "p95": 0.6, "max": 1.1},
            "seed_mae": 0.012,
            "camera_position_error_mm": {"mean": 22.0, "median": 21.5, "p95": 30.0, "max": 40.0},
        },
        "test": {"rows": 0},
    },
    "ik": {  # small figures print with exponents ("6.41e-05"): at 700 px they must not wrap at the "-"
        "train": {
            "rows": 900,
            "fk_of_ik_position_error_mm": {"median": 2.1, "p95": 6.3},
            "fk_of_ik_orientation_error_deg": {"median": 6.41e-05, "p95": 1.23e-04},
            "joint_error_deg": {"median": 7.77e-05, "p95": 2.5e-04},
            "fk_model_of_ik_position_error_mm": {"median": 3.21e-05, "p95": 9.87e-05},
            "seed_mae": 6.41e-05,
        },
        "val": {
            "rows": 100,
            "fk_of_ik_position_error_mm": {"median": 2.4, "p95": 7.0},
            "fk_of_ik_orientation_error_deg": {"median": 6.52e-05, "p95": 1.31e-04},
            "joint_error_deg": {"median": 8.01e-05, "p95": 2.7e-04},
            "fk_model_of_ik_position_error_mm": {"median": 3.33e-05, "p95": 1.01e-04},
            "seed_mae": 6.6e-05,
        },
        "test": {"rows": 0},
    },
    "epochs": 180,
}


@pytest.fixture(scope="module")
def dataset() -> tuple[pd.DataFrame, dict[str, Any], dict[tuple[str, int], FrameEvidence]]:
    samples = fake_samples({"session_a": 900, "session_b": 600, "session_c": 300}, frozen_joint_6=True)
    summary = fake_summary(samples, failed={"session_broken": "session_broken.bag: Bag index looks damaged"})
    summary["recordings"]["session_a"]["problems"] = ["/camera/color/image_raw: 2 frames with backward stamps"]
    summary["recordings"]["session_a"]["camera"] = CAMERA
    summary["recordings"]["session_b"]["camera"] = CAMERA
    summary["problems"] = ["split val has 2 trajectories only"]
    evidence = fake_evidence(samples, select_contact_sheet_frames(samples, per_status=6))
    return samples, summary, evidence


@pytest.fixture(scope="module")
def model_figure(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("eval") / "fk_error_histogram.png"
    image = np.full((120, 200, 3), 255, np.uint8)
    cv2.rectangle(image, (20, 20), (180, 100), (40, 90, 200), -1)
    cv2.imwrite(str(path), image)
    return path


@pytest.fixture(scope="module")
def full_page(dataset, model_figure) -> str:
    samples, summary, evidence = dataset
    return build_report(samples, summary, evidence, METRICS, [model_figure], calibration=CALIBRATION)


@pytest.fixture(scope="module")
def offset_page() -> tuple[pd.DataFrame, str]:
    """A well-exposed session whose camera pose is off by 20 mm in x (and taken from params): calibrate."""
    samples = fake_samples({"offset_rec": 600}, seed=11, noise=0.25, offset_m=(0.020, 0.0, 0.0))
    summary = fake_summary(samples)
    summary["recordings"]["offset_rec"]["detection"]["camera_transform_source"] = "params"
    strict = QaParams(min_split_trajectories=50, min_accepted_share=0.99)  # thresholds come from qa
    return samples, build_report(samples.drop(columns=["led_confidence", "online_distance_m"]), summary, qa=strict)


class _Cells(HTMLParser):
    """Collects text by id, the status-table cells keyed by (recording, status), and rows of chosen tables."""

    def __init__(self) -> None:
        super().__init__()
        self.by_id: dict[str, str] = {}
        self.status_cells: dict[tuple[str, str], int] = {}
        self.headings: list[str] = []
        self.img_classes: list[str] = []
        self.tables: dict[str, list[list[str]]] = {}
        self._id: str | None = None
        self._recording: str | None = None
        self._status: str | None = None
        self._heading = False
        self._table: str | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if a.get("id"):
            self._id = a["id"]
        if tag == "table":
            self._table = a.get("id") or ""
            self.tables.setdefault(self._table, [])
        if tag == "tr":
            self._recording = a.get("data-recording") or ("TOTAL" if a.get("class") == "total" else None)
            if self._table is not None:
                self.tables[self._table].append([])
        if tag in ("td", "th"):
            self._status = a.get("data-status")
            self._cell = []
        if tag == "h2":
            self._heading = True
            self.headings.append("")
        if tag == "img":
            self.img_classes.append(a.get("class") or "")

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th"):
            self._status = None
            if self._table is not None and self._cell is not None:
                self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        if tag == "table":
            self._table = None
        if tag == "h2":
            self._heading = False

    def handle_data(self, data: str) -> None:
        if self._id is not None and data.strip():
            self.by_id.setdefault(self._id, data.strip())
        if self._status and self._recording:
            self.status_cells[(self._recording, self._status)] = int(data)
        if self._cell is not None:
            self._cell.append(data)
        if self._heading:
            self.headings[-1] += data


def parse(page: str) -> _Cells:
    cells = _Cells()
    cells.feed(page)
    return cells


def rows_of(page: str, table_id: str) -> list[dict[str, str]]:
    """A table's body rows as {header: cell text}."""
    rows = parse(page).tables[table_id]
    return [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]


def verdict_reasons(page: str) -> list[str]:
    """The verdict's reasons, HTML-unescaped (links kept as tags)."""
    block = re.search(r'<ul class="why">(.*?)</ul>', page, flags=re.S)
    return [html.unescape(r) for r in re.findall(r"<li>(.*?)</li>", block.group(1), flags=re.S)] if block else []


WITHOUT_CALIBRATION = [t for i, t in SECTIONS if i != "calibration"]


# ------------------------------------------------------------------------------------------------
# content


def test_report_has_every_section_heading_in_order(full_page) -> None:
    assert parse(full_page).headings == [f"{i + 1}. {title}" for i, (_, title) in enumerate(SECTIONS)]
    page = build_report(pd.DataFrame(), None)  # the calibration section appears only with a calibration
    assert [h.split(". ", 1)[1] for h in parse(page).headings] == WITHOUT_CALIBRATION


def test_status_counts_shown_equal_the_samples_counts(dataset, full_page) -> None:
    samples, _, _ = dataset
    cells = parse(full_page)
    for (recording, status), count in samples.groupby(["recording", "status"]).size().items():
        assert cells.status_cells[(recording, status)] == count
    for status in STATUSES:
        assert cells.status_cells[("TOTAL", status)] == int((samples["status"] == status).sum())
        assert cells.status_cells[("session_broken", status)] == 0
    assert cells.status_cells[("TOTAL", "total")] == len(samples)
    accepted = int((samples["status"] == "accepted").sum())
    assert cells.by_id["total-frames"] == str(len(samples))
    assert cells.by_id["total-accepted"].startswith(f"{accepted} (")
    assert cells.by_id["total-recordings"] == "4"
    assert cells.by_id["total-failed"] == "1"


def verdict_status_counts(page: str) -> dict[str, int]:
    """The verdict box's per-status frame counts (its own table, inside the box)."""
    box = re.search(r'<div class="verdict .*?</table>', page, flags=re.S).group(0)
    return {s: int(n) for s, n in re.findall(r'<tr data-status="([^"]+)">.*?data-count="(\d+)"', box)}


def test_the_verdict_box_breaks_the_frames_down_by_status_and_kind(dataset, full_page) -> None:
    samples = dataset[0]
    expected = {s: int((samples["status"] == s).sum()) for s in STATUSES}
    assert verdict_status_counts(full_page) == expected
    with_detail = samples.assign(status_detail=np.where(samples["status"] == "depth_invalid", "no_depth_frame", None))
    with_detail.loc[with_detail.index[with_detail["status"] == "depth_invalid"][:3], "status_detail"] = "x"
    page = build_report(with_detail, fake_summary(samples))
    n = expected["depth_invalid"]
    kinds = {r["status"]: r["kinds (status_detail)"] for r in rows_of(page, "verdict-statuses")}
    assert kinds["depth_invalid"] == f"no_depth_frame {n - 3} · x 3" and kinds["accepted"] == "—"
    clean = fake_samples({"clean_1": 400, "clean_2": 400}, seed=3, noise=0.25)
    ok = build_report(clean, fake_summary(clean), qa=QaParams(min_split_trajectories=1, min_split_frames=10))
    assert '<span class="badge ok">' in ok
    assert verdict_status_counts(ok) == {s: int((clean["status"] == s).sum()) for s in STATUSES}


def test_every_verdict_reason_names_its_figure_threshold_and_section(full_page) -> None:
    reasons = verdict_reasons(full_page)
    text = " ".join(reasons)
    assert "NEEDS ATTENTION" in full_page
    assert "1 of 4 recordings failed: session_broken" in text and "qa.max_failed_recordings" in text
    assert "joint_6 is (near-)constant" in text and "qa.constant_joint_std_rad" in text
    assert "2 problems reported by the pipeline" in text
    for reason in reasons:
        link = re.search(r'see <a href="#([a-z-]+)">(\d+)\. ([^<]+)</a>', reason)
        assert link, reason
        assert dict(SECTIONS)[link.group(1)] == link.group(3)
    threshold_reasons = [r for r in reasons if "qa." in r]
    assert all("measured: " in r and "threshold: " in r for r in threshold_reasons)
    assert "WARNING: (near-)constant" in full_page
    assert "session_broken</b> failed: session_broken.bag: Bag index looks damaged" in full_page


def test_the_pages_verdict_is_qa_reasons_of_its_records_and_no_section_adds_one(
    dataset, full_page, model_figure, monkeypatch
) -> None:
    import pipeline.report.page as page_module
    from pipeline.report.checks import qa_reasons, sample_stats
    from pipeline.report.context import build_context
    from pipeline.report.qa import Reason

    samples, summary, evidence = dataset
    ctx = build_context(samples, summary, QaParams())  # the records alone: no section rendered
    decided = qa_reasons(ctx.summary, sample_stats(ctx), ctx.qa)
    shown = verdict_reasons(full_page)
    assert len(shown) == len(decided) >= 3
    assert [re.match(r"<b>(.*?)</b>", text, flags=re.S).group(1) for text in shown] == [r.message for r in decided]
    # whatever qa_reasons says is the whole verdict: rendering every section (calibration, model, contact sheet)
    # adds nothing, and the breakdown and facts still render
    args = (samples, summary, evidence, METRICS, [model_figure])
    monkeypatch.setattr(page_module, "qa_reasons", lambda *a: [])
    ok = build_report(*args, calibration=CALIBRATION)
    assert '<span class="badge ok">OK</span>' in ok and verdict_reasons(ok) == []
    assert verdict_status_counts(ok) == verdict_status_counts(full_page)
    monkeypatch.setattr(page_module, "qa_reasons", lambda *a: [Reason("the one reason", section="joints")])
    (text,) = verdict_reasons(build_report(*args, calibration=CALIBRATION))
    assert text.startswith("<b>the one reason</b>")


def test_a_systematic_camera_offset_is_diagnosed_and_named_in_the_verdict(offset_page) -> None:
    samples, page = offset_page
    reasons = " ".join(verdict_reasons(page))
    assert "splits too small" in reasons and ">= 50 trajectories (qa.min_split_trajectories)" in reasons
    accepted = (samples["status"] == "accepted").mean()
    assert f"measured: {100 * accepted:.1f} % of 600 frames accepted" in reasons
    assert ">= 99 % (qa.min_accepted_share)" in reasons
    assert "systematic offset: calibrate" in reasons and "offset_rec: x +" in reasons
    assert "camera pose taken from params" in reasons and "qa.allow_camera_from_params" in reasons
    row = next(r for r in rows_of(page, "residual-table") if r["recording"] == "offset_rec")
    assert row["diagnosis"] == "systematic offset: calibrate"
    mean_x = float(row["x (mm)"].split(" ± ")[0])
    # the injected 20 mm comes back within 1 mm (measured 0.1-0.3 mm: noise and gate selection)
    assert abs(mean_x - 20.0) < 1.0
    for axis in ("y (mm)", "z (mm)"):
        assert abs(float(row[axis].split(" ± ")[0])) < 1.0
    # no y/z offset is claimed
    assert not re.search(r"offset_rec: [^;]*\b[yz] [+-]", reasons)


def test_a_clean_dataset_gets_the_ok_badge_and_thresholds_come_from_qa_params() -> None:
    samples = fake_samples({"clean_1": 400, "clean_2": 400}, seed=3, noise=0.25)
    loose = QaParams(min_split_trajectories=1, min_split_frames=10)
    page = build_report(samples, fake_summary(samples), qa=loose)
    assert '<span class="badge ok">OK</span>' in page and "NEEDS ATTENTION" not in page
    assert "2 recordings read" in page and "every QA threshold met" in page


def test_many_frames_just_above_the_gate_are_a_reason() -> None:
    samples = fake_samples({"tight": 500}, seed=12, noise=0.25)
    gated = samples["status"].isin(["accepted", "rmse_above_gate"])
    samples.loc[gated, "rmse"] = np.linspace(0.020, 0.028, int(gated.sum()))  # 3/8 of them in (25, 30] mm
    samples.loc[gated, "status"] = np.where(samples.loc[gated, "rmse"] > 0.025, "rmse_above_gate", "accepted")
    samples.loc[samples["status"] != "accepted", "split"] = None
    thin = samples[["recording", "frame_index", "stamp_ns", "status", "rmse", "trajectory_id", "split"]]
    page = build_report(thin, fake_summary(samples), qa=QaParams(min_split_trajectories=1, min_split_frames=1))
    reason = next(r for r in verdict_reasons(page) if "just above the gate" in r)
    share = float(re.search(r"\(([\d.]+) %\)", reason).group(1))
    assert abs(share - 37.5) < 1.0 and "qa.max_near_gate_share" in reason


def test_trajectory_table_has_short_ids_exact_hashes_and_true_counts(dataset, full_page) -> None:
    samples, _, _ = dataset
    rows = rows_of(full_page, "trajectory-table")
    expected = samples.groupby(["recording", "trajectory_id"]).agg(
        frames=("status", "size"), accepted=("status", lambda s: (s == "accepted").mean())
    )
    assert len(rows) == len(expected)
    for recording in ("session_a", "session_b"):
        mine = [r for r in rows if r["trajectory"].startswith(recording + ":")]
        assert [r["trajectory"] for r in mine] == [f"{recording}:T{k:02d}" for k in range(1, len(mine) + 1)]
    for r in rows:
        recording = r["trajectory"].split(":")[0]
        tid = int(r["stable id (trajectory_id)"])
        assert tid >= TRAJECTORY_BASE  # exact 63-bit ids, not float64-rounded
        truth = expected.loc[(recording, tid)]
        assert int(r["frames"]) == truth["frames"]
        assert abs(float(r["accepted"].rstrip(" %")) - 100 * truth["accepted"]) <= 0.5


def test_dwell_and_move_trajectories_are_told_apart() -> None:
    samples = fake_samples({"dm": 300}, seed=13, noise=0.25)
    t = (samples["stamp_ns"] - samples["stamp_ns"].min()) * 1e-9
    still = t < 5.0  # the first 5 s: the arm holds still
    for k in range(1, 7):
        column = samples[f"joint_{k}"]
        samples.loc[still & column.notna(), f"joint_{k}"] = 0.1 * k
    samples["trajectory_id"] = np.where(still, 7, 8)
    keep = ["recording", "frame_index", "stamp_ns", "status", *(f"joint_{k}" for k in range(1, 7)), "trajectory_id"]
    page = build_report(samples[keep], fake_summary(samples))
    kinds = {r["stable id (trajectory_id)"]: r["kind"] for r in rows_of(page, "trajectory-table")}
    assert kinds == {"7": "dwell", "8": "move"}
    assert parse(page).img_classes.count("figure") >= 1


def test_figure_count_matches_the_sections_that_have_data(dataset, full_page) -> None:
    _, _, evidence = dataset
    classes = parse(full_page).img_classes
    # status bars, 3 time lines, rmse, residuals, workspace, joints, latency, detection, online,
    # calibration residuals and offset curve, one evaluation figure
    assert classes.count("figure") == 14
    assert classes.count("crop") == len(evidence)
    assert classes.count("thumb") == len(evidence)
    assert 'data-figures="14"' in full_page
    assert "fk_error_histogram.png" in full_page


def _charts(page: str) -> dict[str, ElementTree.Element]:
    """The page's charts by alt text, each parsed from its data: URI as an SVG document."""
    out = {}
    for alt, width, height, data in re.findall(
        r'<img class="figure" alt="([^"]*)" width="(\d+)" height="(\d+)" src="data:image/svg\+xml;base64,([^"]+)"',
        page,
    ):
        root = ElementTree.fromstring(base64.b64decode(data))
        assert root.tag == SVG_NS + "svg" and (root.get("width"), root.get("height")) == (width, height)
        out[html.unescape(alt)] = root
    return out


def test_charts_are_self_contained_svg_that_carry_the_data(dataset, full_page) -> None:
    from pipeline.report.figures import MAX_POINTS, REJECTED_COLOUR, STATUS_COLOURS

    samples, _, _ = dataset
    charts = _charts(full_page)
    assert len(charts) == 13  # every figure but the evaluation PNG is drawn here, as SVG
    for root in charts.values():
        tags = {e.tag.removeprefix(SVG_NS) for e in root.iter()}
        assert tags <= {"svg", "rect", "defs", "clipPath", "g", "path", "text", "circle"}, tags  # no script, image
        hrefs = [v for e in root.iter() for k, v in e.attrib.items() if k.endswith("href")]
        assert not hrefs
    totals = samples["recording"].value_counts()
    bars = [t for t in svg_texts(charts["frame status share per recording"]) if t.endswith(" frames")]
    per_recording = [f"{totals.get(r, 0)} frames" for r in ("session_a", "session_b", "session_broken", "session_c")]
    assert bars == [f"{len(samples)} frames", *per_recording]
    accepted = int((samples["status"] == "accepted").sum())
    with_fk = samples["end_effector_x"].notna()
    workspace = charts["workspace coverage projections"]
    legend = svg_texts(workspace)
    assert f"accepted ({int((with_fk & (samples['status'] == 'accepted')).sum())})" in legend
    assert f"rejected ({int((with_fk & (samples['status'] != 'accepted')).sum())})" in legend
    drawn = int((with_fk & (samples["status"] == "accepted")).sum())
    assert svg_dots(workspace, STATUS_COLOURS["accepted"]) == 3 * min(drawn, MAX_POINTS)  # three projections
    assert svg_dots(workspace, REJECTED_COLOUR) == 3 * int((with_fk & (samples["status"] != "accepted")).sum())
    for name in ("session_a", "session_b", "session_c"):
        timeline = charts[f"status and RMSE over time: {name}"]
        mine = samples[samples["recording"] == name]
        assert name in svg_texts(timeline)
        for status, count in mine["status"].value_counts().items():
            assert f"{status} ({count})" in svg_texts(timeline)
        assert sum(svg_dots(timeline, c) for c in STATUS_COLOURS.values()) == int(mine["rmse"].notna().sum())
    assert "gate 25 mm" in svg_texts(charts["RMSE histogram with the gate"])
    assert accepted and "joint_6 CONSTANT" in svg_texts(charts["joint histograms over accepted frames"])


def test_chart_text_reads_at_10_px_in_a_700_px_window_and_cell_numbers_do_not_wrap(full_page) -> None:
    from pipeline.report.svg import MIN_SHOWN_TEXT_PX, NARROW_COLUMN_PX

    charts = re.findall(r'src="data:image/svg\+xml;base64,([^"]+)"', full_page)
    assert len(charts) >= 10
    for encoded in charts:
        root = ElementTree.fromstring(base64.b64decode(encoded))
        width, base = float(root.get("width")), float(root.get("font-size"))
        sizes = [float(t.get("font-size") or base) for t in root.iter("{http://www.w3.org/2000/svg}text")]
        shown = min(sizes) * min(1.0, NARROW_COLUMN_PX / width)  # scaled down to the column, never up
        assert shown >= MIN_SHOWN_TEXT_PX, (root.findtext(".//{http://www.w3.org/2000/svg}text"), shown)
    # every number in a table cell sits in a span that does not wrap (the browser test measures the lines)
    for cell in re.findall(r"<td[^>]*>(.*?)</td>", full_page, flags=re.S):
        bare = re.sub(r'<span class="num">[^<]*</span>|<[^>]+>|&#?\w+;', " ", cell)
        assert not re.search(r"(?<![\w.])\d", bare), cell
    assert '<span class="num">6.41e-05</span> / <span class="num">0.000123</span>' in full_page


def test_charts_stay_valid_svg_on_degenerate_data() -> None:
    for frames, change in ((1, "none"), (2, "one stamp"), (5, "no rmse"), (30, "one position")):
        samples = fake_samples({"r": frames, "q": max(1, frames // 2)}, seed=frames)
        if change == "one stamp":
            samples["stamp_ns"] = samples["stamp_ns"].iloc[0]
        elif change == "no rmse":
            samples["rmse"] = np.nan
        elif change == "one position":
            samples[["end_effector_x", "end_effector_y", "end_effector_z"]] = 0.25
        page = build_report(samples, fake_summary(samples))
        for data in re.findall(r'src="data:image/svg\+xml;base64,([^"]+)"', page):
            svg = base64.b64decode(data)
            ElementTree.fromstring(svg)
            assert b"nan" not in svg and b"inf" not in svg, change


def test_compiled_templates_are_cached_and_a_damaged_cache_only_means_compiling(tmp_path, monkeypatch) -> None:
    from pipeline.report import page as page_module

    samples = fake_samples({"c": 90}, seed=2)
    summary = fake_summary(samples)
    expected = build_report(samples, summary)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    page_module._environment.cache_clear()
    try:
        assert build_report(samples, summary) == expected
        cached = sorted((tmp_path / "armpipe" / "templates").iterdir())
        assert len(cached) == 2  # the page and its macros
        for path in cached:
            path.write_bytes(b"not a jinja2 cache file")
        page_module._environment.cache_clear()
        assert build_report(samples, summary) == expected
        assert all(path.read_bytes()[:2] == b"j2" for path in cached)  # compiled again and rewritten
        (tmp_path / "armpipe" / "templates").chmod(0o777)  # writable by others: not trusted, not used
        page_module._environment.cache_clear()
        assert page_module._template_cache() is None
        assert build_report(samples, summary) == expected
        blocked = tmp_path / "not-a-directory"
        blocked.write_text("")
        monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
        page_module._environment.cache_clear()
        assert build_report(samples, summary) == expected  # no cache to be had: built all the same
    finally:
        page_module._environment.cache_clear()


def _decode(encoded: str) -> np.ndarray:
    return cv2.cvtColor(
        cv2.imdecode(np.frombuffer(base64.b64decode(encoded), np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )


def test_contact_sheet_tiles_show_detection_fk_projection_and_depth(dataset, full_page) -> None:
    samples, _, evidence = dataset
    by_key = samples.set_index(["recording", "frame_index"])
    tiles = re.findall(r'<figure class="tile [^"]+">(.*?)</figure>', full_page, flags=re.S)
    assert len(tiles) == len(evidence)
    checked_fk = 0
    for tile in tiles:
        caption = re.search(r"<figcaption>(.*?)</figcaption>", tile, flags=re.S).group(1)
        rec, frame = re.match(r"(\S+) · frame (\d+)<br>", caption).groups()
        row = by_key.loc[(rec, int(frame))]
        assert f"stamp {int(row['stamp_ns'])}" in caption  # recording, frame and stamp on every tile
        images = dict(re.findall(r'<img class="(\w+)" alt="[^"]*"[^>]* src="data:image/png;base64,([^"]+)"', tile))
        crop = _decode(images["crop"])
        cyan_crop = (crop == (0, 255, 255)).all(axis=2)
        assert cyan_crop.any() == bool(np.isfinite(row["led_u"]))
        if not np.isfinite(row["led_u"]):
            assert "detection: none" in caption
        thumb = _decode(images["thumb"])
        factor = thumb.shape[1] / int(CAMERA["width"] * THUMB_SCALE)
        if np.isfinite(row["led_u"]):
            cyan = np.argwhere((thumb == (0, 255, 255)).all(axis=2))
            centre = (
                ((row["led_v"] + 0.5) * THUMB_SCALE - 0.5) * factor,
                ((row["led_u"] + 0.5) * THUMB_SCALE - 0.5) * factor,
            )
            assert np.abs(cyan.mean(axis=0) - np.array(centre)).max() < 1.5  # the circle is centred on it
        if not np.isfinite(row["end_effector_x"]):
            assert "FK: no joint state" in caption
        elif rec == "session_c":
            assert "FK not projected: summary has no camera for this recording" in caption
        else:
            uv = world_to_pixels(
                CAMERA, np.array([[row["end_effector_x"], row["end_effector_y"], row["end_effector_z"]]])
            )[0]
            want = ((uv[1] + 0.5) * THUMB_SCALE - 0.5) * factor, ((uv[0] + 0.5) * THUMB_SCALE - 0.5) * factor
            magenta = (thumb == (255, 0, 255)).all(axis=2)
            y, x = (int(np.rint(c)) for c in want)
            assert magenta[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].any()  # the cross passes through it
            checked_fk += 1
        assert ("depth" in images) == (row["status"] == "depth_invalid")
        if "depth" in images:
            depth = _decode(images["depth"])
            assert ((depth == (200, 0, 200)).all(axis=2) | (depth == (40, 0, 40)).all(axis=2)).all()  # all invalid
    assert checked_fk >= 10
    for status in STATUSES:
        shown = sum(1 for k in evidence if by_key.loc[k, "status"] == status)
        if shown:
            assert f"({shown} shown of {int((samples['status'] == status).sum())})" in full_page


def test_depth_invalid_tiles_state_the_figures_the_decision_used() -> None:
    samples = fake_samples({"rec": 60}, seed=6)
    rows = samples.index[:3]
    samples.loc[rows, "status"] = "depth_invalid"
    samples["status_detail"] = None
    samples.loc[rows, "status_detail"] = ["too_few_valid_pixels", "no_depth_frame", "too_few_valid_pixels"]
    samples.loc[rows, "depth_valid_fraction"] = [5 / 49, np.nan, 12 / 49]
    samples.loc[rows, "led_u"] = [100.4, 200.0, 3.2]  # the last one near the frame's left edge
    samples.loc[rows, "led_v"] = [50.6, 60.0, 40.0]
    summary = fake_summary(samples)
    summary["params"]["depth"] = {"window_px": 3, "min_valid_fraction": 0.3, "min_m": 0.1, "max_m": 3.0}
    window = np.full((17, 17), 0.8)  # the kept window (17 x 17) is mostly valid: the decision's 7 x 7 is not
    window[5:12, 5:12] = np.nan
    evidence = {}
    for i, (u, v) in zip(rows, ((100.4, 50.6), (200.0, 60.0), (3.2, 40.0)), strict=True):
        origin = (max(round(u) - 8, 0), max(round(v) - 8, 0))
        evidence[("rec", int(samples.loc[i, "frame_index"]))] = FrameEvidence(
            crop=np.zeros((48, 48, 3), np.uint8), depth_window_m=window, window_origin=origin
        )
    page = build_report(samples, summary, evidence)
    tiles = re.findall(r'<figure class="tile st-depth_invalid">(.*?)</figure>', page, flags=re.S)
    assert len(tiles) == 3
    first, second, third = (html.unescape(t) for t in tiles)
    assert "5 of 7×7 px on the LED's surface: 0.10 < 0.3 (depth.min_valid_fraction)" in first
    assert "depth: too_few_valid_pixels" in first and "of 289" not in page
    assert "depth: no depth frame paired with this color frame" in second and "7×7 px" not in second
    assert "12 of 7×7 px on the LED's surface: 0.24 < 0.3" in third
    image = _decode(re.search(r'<img class="depth"[^>]* src="data:image/png;base64,([^"]+)"', first).group(1))
    factor = (image.shape[0] - 2) // 17  # enlarged, with a pixel of room for the outline on each side
    white = np.argwhere((image == (255, 255, 255)).all(axis=2))
    # the LED's pixel (100, 51) sits at (8, 8) of the window: the square is window pixels 5..11, outlined just outside
    assert white.min(axis=0).tolist() == [5 * factor, 5 * factor]
    assert white.max(axis=0).tolist() == [12 * factor + 1, 12 * factor + 1]
    edge = _decode(re.search(r'<img class="depth"[^>]* src="data:image/png;base64,([^"]+)"', third).group(1))
    white = np.argwhere((edge == (255, 255, 255)).all(axis=2))
    assert white.min(axis=0).tolist() == [5 * factor, 0]  # u 3: the square is clipped at the window's column 0


def test_a_tile_off_its_neighbours_says_why_its_rmse_within_the_gate_was_rejected() -> None:
    """rmse_above_gate tiles show the RMSE; one the neighbour check rejected (within the gate) says so, with the
    recording's threshold, and every other rejected tile names its kind."""
    samples = fake_samples({"rec": 60}, seed=6)
    rows = samples.index[:3]
    samples.loc[rows, "status"] = ["rmse_above_gate", "rmse_above_gate", "led_not_found"]
    samples["status_detail"] = None
    samples.loc[rows, "status_detail"] = ["off_neighbours", "above_allow_rmse", "second_light"]
    summary = fake_summary(samples)
    summary["recordings"]["rec"]["calibration_applied"] = {
        "camera_source": "calibrated",
        "camera_time_offset_s": 0.0,
        "gate_model": "calibrated",
        "arm": "calibrated",
        "gate_allow_rmse_m": 0.0118,
        "neighbour_allow_rmse_m": 0.0015,
        "off_neighbours_frames": 1,
    }
    evidence = {
        ("rec", int(samples.loc[i, "frame_index"])): FrameEvidence(crop=np.zeros((48, 48, 3), np.uint8)) for i in rows
    }
    page = html.unescape(build_report(samples, summary, evidence))
    assert (
        "rmse_above_gate: off_neighbours (the residual camera - FK is off its neighbours' median by more than "
        "1.50 mm RMSE)" in page
    )
    assert "rmse_above_gate: above_allow_rmse" in page
    assert "led_not_found: second_light (two lights where this arm's LED is expected" in page


def test_contact_sheet_accepts_bare_crops_and_bounds_the_sample() -> None:
    samples = fake_samples({"one": 400, "two": 400}, seed=9)
    thin = samples[["recording", "frame_index", "status", "led_u", "rmse"]]
    every = {
        key: np.zeros((48, 48, 3), np.uint8) for key in zip(samples["recording"], samples["frame_index"], strict=True)
    }
    page = build_report(thin, {}, every)
    accepted = int((samples["status"] == "accepted").sum())
    assert f"({CONTACT_SHEET_PER_STATUS} shown of {accepted})" in page
    assert page.count('<img class="crop"') == sum(
        min(CONTACT_SHEET_PER_STATUS, int((samples["status"] == s).sum())) for s in STATUSES
    )
    assert "no full frame given" in page
    numpy_keys = {(np.str_(r), np.int64(f)): v for (r, f), v in list(every.items())[:3]}
    assert build_report(thin, {}, numpy_keys).count('<img class="crop"') == 3


def test_model_metrics_are_split_by_metric_tables(full_page) -> None:
    labels = {r["split"]: r for r in rows_of(full_page, "metrics-fk-labels")}
    assert list(labels) == ["train", "val", "test"]
    assert labels["val"]["position error (mm)"] == "1 / 2.9"
    assert labels["test"]["rows"] == "0" and labels["test"]["position error (mm)"] == "n/a"
    camera = {r["split"]: r for r in rows_of(full_page, "metrics-fk-camera")}
    assert camera["val"]["camera position error (mm)"] == "21.5 / 30"
    ik = {r["split"]: r for r in rows_of(full_page, "metrics-ik-labels")}
    assert ik["train"]["FK(IK) position error (mm)"] == "2.1 / 6.3"
    other = {r["metric"]: r["value"] for r in rows_of(full_page, "metrics-table")}
    assert other == {"label_source": "fk", "epochs": "180"}


def test_metric_columns_have_one_order_whether_run_or_dvc_wrote_the_report() -> None:
    import json

    samples = fake_samples({"rec": 200}, seed=3)[["recording", "frame_index", "status"]]
    as_run = {**METRICS, "fk": {s: dict(reversed(list(v.items()))) for s, v in METRICS["fk"].items()}}
    as_dvc = json.loads(json.dumps(METRICS, sort_keys=True))  # dvc repro reads metrics.json back, keys sorted
    pages = [build_report(samples, {}, metrics=m) for m in (METRICS, as_run, as_dvc)]
    headers = [parse(page).tables["metrics-fk-labels"][0] for page in pages]
    assert headers[0] == ["split", "rows", "position error (mm)", "orientation error (deg)", "seed MAE (raw outputs)"]
    assert headers[1] == headers[0] and headers[2] == headers[0]
    model_part = [page[page.index('id="model"') : page.index('id="problems"')] for page in pages]
    assert model_part[1] == model_part[0] and model_part[2] == model_part[0]


def test_calibration_section_shows_parameters_and_residuals_before_and_after(full_page) -> None:
    params = {r["parameter"]: r for r in rows_of(full_page, "calibration-parameters")}
    assert params["camera.x"]["change ± std"] == "+0.0031 ± 0.0002"
    assert params["camera.x"]["change / std"] == "15.5"
    assert params["joint_1.d"]["treatment"] == "fixed"
    residuals = rows_of(full_page, "calibration-residuals")
    held = {r["model"]: r for r in residuals if r["frames of"] == "held out"}
    assert held["before"]["x (mm)"] == "+30.0 ± 3.2" and held["after"]["median RMSE (mm)"] == "1.60"
    assert "+21.0" in full_page  # the time offset in ms


def test_small_bugs_stay_fixed() -> None:
    samples = fake_samples({"rec": 600}, seed=4, noise=0.25)
    summary = fake_summary(samples)
    entry = summary["recordings"]["rec"]
    entry["sync"].update(
        duplicate_stamps={"color": 0, "depth": 0, "joint_states": 0},
        backward_stamps={"color": 2, "depth": 0, "joint_states": 0},
        joint_gaps=2,
        longest_joint_gap_s=0.24,
        frames_without_joints=14,
    )
    entry["inventory"]["topics"].append(
        {"name": "/right_arm/joint_states", "type": "t", "count": 791, "median_rate_hz": None}
    )
    page = build_report(samples[["recording", "frame_index", "status"]], summary)
    sync_row = rows_of(page, "sync-table")[0]
    assert sync_row["duplicate stamps"] == "0" and sync_row["backward stamps"] == "color 2"
    assert "not measured (not read)" in page
    assert "rec: joint_states has 2 gaps" in page and "(longest 0.24 s" in page
    assert parse(page).by_id["total-problems"] == "1"
    assert "All 1 recordings" not in page


def test_detection_table_counts_frames_marked_occluded_or_jumping() -> None:
    samples = fake_samples({"a": 200, "b": 100}, seed=14)
    samples["led_jump"] = samples["frame_index"] % 10 == 0
    samples["led_occluded"] = (samples["frame_index"] % 25 == 0) & (samples["recording"] == "a")
    thin = samples[["recording", "frame_index", "status", "led_confidence", "led_occluded", "led_jump"]]
    rows = {r["recording"]: r for r in rows_of(build_report(thin, {}), "detection-table")}
    assert (rows["a"]["marked jumps"], rows["b"]["marked jumps"]) == ("20", "10")
    assert (rows["a"]["marked occluded"], rows["b"]["marked occluded"]) == ("8", "0")


def test_summary_counts_that_disagree_with_samples_are_a_problem() -> None:
    samples = fake_samples({"rec": 300}, seed=4)
    summary = fake_summary(samples)
    summary["recordings"]["rec"]["counts"]["accepted"] += 5
    page = build_report(samples[["recording", "frame_index", "status"]], summary)
    assert "rec: summary counts differ from samples.parquet (accepted" in page
    assert "NEEDS ATTENTION" in page


def test_report_degrades_gracefully_when_inputs_are_missing() -> None:
    samples = fake_samples({"only": 120}, seed=5)
    thin = samples[["recording", "frame_index", "status"]]
    for page in (
        build_report(thin, {}),
        build_report(thin, {"recordings": {"only": {"ok": True}}}),
        build_report(pd.DataFrame(), None),
        build_report(thin, {"recordings": {"only": {"sync": {"latency_ms": {"/t": {"hist": {"edges": [1]}}}}}}}),
    ):
        assert [h.split(". ", 1)[1] for h in parse(page).headings] == WITHOUT_CALIBRATION
        assert NOT_AVAILABLE in page
    bare = build_report(pd.DataFrame(), None)
    assert "NEEDS ATTENTION" in bare and "qa/summary.json is not available" in bare
    assert "Model metrics (no model trained): not available" in bare
    assert "Image crops: not available" in bare
    from_summary = build_report(pd.DataFrame(), {"metrics": {"fk": {"rmse_mm": 1.5}}}, model_figures=[Path("gone.png")])
    assert "fk.rmse_mm" in from_summary and "Evaluation figure gone.png: not available" in from_summary


def test_two_builds_of_the_same_inputs_are_byte_identical(dataset, model_figure, full_page, tmp_path) -> None:
    samples, summary, evidence = dataset
    written = write_report(
        tmp_path / "qa" / "report.html", samples, summary, evidence, METRICS, [model_figure], calibration=CALIBRATION
    )
    assert written.read_bytes() == full_page.encode("utf-8")
    assert sorted(p.name for p in written.parent.iterdir()) == ["report.html"]  # no temp files left


def test_a_recording_named_script_is_escaped() -> None:
    evil = "<script>alert(1)</script>"
    samples = fake_samples({evil: 200, "ok$rec$": 100}, seed=6)
    summary = fake_summary(samples)
    summary["recordings"][evil]["problems"] = ['<img src=x onerror="alert(2)">']
    summary["recordings"][evil]["inventory"]["topics"][0]["name"] = "</table><b>"
    crops = fake_crops(samples, select_contact_sheet_frames(samples, per_status=2))
    keep = ["recording", "frame_index", "stamp_ns", "status", "rmse", "led_u", "led_v"]  # "$" still in figures
    page = build_report(samples[keep], summary, crops)
    scripts = re.findall(r"<script>(.*?)</script>", page, flags=re.S)
    assert len(scripts) == 1 and "alert" not in scripts[0]
    assert "onerror=" not in page.replace("onerror=&#34;", "").replace("onerror=&quot;", "")
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&lt;/table&gt;&lt;b&gt;" in page
    assert parse(page).status_cells[(evil, "total")] == 200


def test_report_loads_nothing_from_outside_and_its_csp_allows_no_inline_code(full_page) -> None:
    page = full_page
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", page, flags=re.I)
    assert "<link" not in page and "url(" not in page and "@import" not in page
    csp = re.search(r'http-equiv="Content-Security-Policy" content="([^"]+)"', page).group(1)
    assert "default-src 'none'" in csp and "unsafe-inline" not in csp and "unsafe-eval" not in csp
    for tag, directive in (("script", "script-src"), ("style", "style-src")):
        (body,) = re.findall(rf"<{tag}>(.*?)</{tag}>", page, flags=re.S)
        digest = base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()
        assert re.search(rf"{directive} 'sha256-{re.escape(digest)}'", csp)  # exactly this block is allowed
    assert " style=" not in page and " on" + "load=" not in page  # no inline styles or handlers to allow


def test_templates_ship_inside_the_package() -> None:
    templates = importlib.resources.files("pipeline") / "templates"
    assert (templates / "report.html.j2").is_file() and (templates / "macros.html.j2").is_file()
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'"jinja2[>=<~]', pyproject, flags=re.I) and "templates/*.j2" in pyproject


# ------------------------------------------------------------------------------------------------
# real browser


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess[str]:
    command = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",
        *args,
    ]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


# Test-only: measures the laid-out page and writes what it found onto <body> (the report has no such code).
LAYOUT_PROBE = (Path(__file__).resolve().parents[1] / "report_layout_probe.js").read_text(encoding="utf-8")


def _body_attribute(body: str, name: str) -> str:
    return html.unescape(re.search(rf'{name}="([^"]*)"', body).group(1))


def _with_probe(page: str) -> str:
    digest = base64.b64encode(hashlib.sha256(LAYOUT_PROBE.encode()).digest()).decode()
    page = page.replace("script-src '", f"script-src 'sha256-{digest}' '", 1)
    return page.replace("</body>", f"<script>{LAYOUT_PROBE}</script></body>", 1)


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium: run scripts/install_chromium.sh")
def test_report_renders_in_headless_chromium_at_1400_and_700_px_without_layout_faults(
    dataset, full_page, tmp_path
) -> None:
    expected_images = full_page.count("<img ")
    samples = dataset[0]
    status_totals = {s: int((samples["status"] == s).sum()) for s in STATUSES}
    for width in (1400, 700):
        report = tmp_path / f"report-{width}.html"
        report.write_text(_with_probe(full_page), encoding="utf-8")
        url = report.as_uri()
        dom = _chromium(
            ["--enable-logging=stderr", "--v=0", f"--window-size={width},1000", "--dump-dom", url],
            tmp_path / f"profile-dom-{width}",
        )
        assert dom.returncode == 0, dom.stderr[-2000:]
        for number, (_, title) in enumerate(SECTIONS, start=1):
            assert f"{number}. {title}</h2>" in dom.stdout
        assert dom.stdout.count("<img ") == expected_images
        body = re.search(r"<body[^>]*>", dom.stdout).group(0)
        assert f'data-images-total="{expected_images}"' in body
        assert f'data-images-loaded="{expected_images}"' in body  # every image decoded (naturalWidth > 0)
        assert int(re.search(r'data-layout-checked="(\d+)"', body).group(1)) >= 15
        assert 'data-layout-problems="none"' in body, (width, body[-1500:])
        attr = functools.partial(_body_attribute, body)
        assert int(attr("data-numbers-checked")) > 500
        assert attr("data-wrapped-numbers") == "none", (width, attr("data-wrapped-numbers"))
        assert int(attr("data-svg-charts")) >= 10 and int(attr("data-svg-texts")) > 200
        assert float(attr("data-svg-text-min")) >= 10.0, (
            width,
            attr("data-svg-text-min"),
            attr("data-svg-text-min-at"),
        )
        shown_counts = dict(kv.split("=") for kv in attr("data-verdict-statuses").split(";"))
        assert shown_counts == {s: str(n) for s, n in status_totals.items()}
        console = [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
        assert not console, console
        assert "Content Security Policy" not in dom.stderr and "Content-Security-Policy" not in dom.stderr

        shot = tmp_path / f"report-{width}.png"
        screen = _chromium(
            [f"--screenshot={shot}", f"--window-size={width},3000", report.as_uri()], tmp_path / f"p-{width}"
        )
        assert screen.returncode == 0 and shot.exists(), screen.stderr[-2000:]
        image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
        assert image.shape[:2] == (3000, width)
        not_white = (image < 235).any(axis=2)
        assert not_white.mean() > 0.03  # text, tables and figures, not a blank page
        # nothing drawn in the right margin: the content fits the width
        assert not not_white[:, width - 6 :].any()
        keep = os.environ.get("ARMPIPE_REPORT_SCREENSHOT")  # to look at the page: copy the screenshots there
        if keep:
            shutil.copy(shot, f"{keep.removesuffix('.png')}-{width}.png")
