"""The dataset QA report: one self-contained HTML file (qa/report.html) read by whoever signs a dataset off.

Inputs are ``samples`` (samples.parquet as a DataFrame), ``summary`` (qa/summary.json), optional image crops for
the contact sheet, model metrics and evaluation figures. Frame-level numbers (status counts, RMSE, coverage,
joint ranges, detection, online distance) are computed from ``samples``, the single source of truth; the
summary supplies what only the readers saw (inventory, sync, errors, problems, parameters), and its per-recording
counts are cross-checked against ``samples``. Anything absent is shown as "not available", never guessed.

The page needs no network and no JavaScript to read: figures are base64 PNG, CSS is inline, and a
Content-Security-Policy forbids every outside load. One tiny inline script only records on ``<body>`` how many
images decoded (for the headless-browser test). Same inputs give byte-identical HTML (no timestamps).
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.atomic import write_text_atomic
from pipeline.errors import DataError
from pipeline.figures import (
    NO_SPLIT_COLOUR,
    SPLIT_COLOURS,
    STATUS_COLOURS,
    crop_png,
    joint_histograms_png,
    latency_histograms_png,
    rgb_from_crop,
    rmse_histogram_png,
    status_bars_png,
    status_colour,
    value_histogram_png,
    workspace_png,
)
from pipeline.schema import SPLITS, STATUSES

# (id, heading) in page order; tests and the README use these.
SECTIONS: tuple[tuple[str, str], ...] = (
    ("verdict", "Verdict"),
    ("inventory", "Inventory"),
    ("status-counts", "Status counts"),
    ("rmse", "RMSE and the gate"),
    ("workspace", "Workspace coverage"),
    ("joints", "Joint ranges"),
    ("sync", "Sync latency"),
    ("detection", "LED detection"),
    ("online", "Online vs offline LED position"),
    ("contact-sheet", "Contact sheet"),
    ("model", "Model metrics"),
    ("problems", "Problems"),
)
JOINTS = tuple(f"joint_{k}" for k in range(1, 7))
CONSTANT_JOINT_STD_RAD = 1e-3  # below this a joint "never moved": a model cannot learn it, a scaler divides by ~0
CONTACT_SHEET_PER_STATUS = 14  # two rows of tiles; crops beyond this are left out (a seeded, spread choice)
NOT_AVAILABLE = "not available"
_NA = "n/a"


# ----------------------------------------------------------------------------------------------------------
# small helpers


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _get(mapping: Any, *keys: str) -> Any:
    """``mapping[k1][k2]...`` or None when any level is missing or not a mapping."""
    for key in keys:
        if not isinstance(mapping, Mapping) or key not in mapping:
            return None
        mapping = mapping[key]
    return mapping


def _float(value: Any) -> float | None:
    if isinstance(value, bool) or value is None:
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def _fmt(value: Any, spec: str = ".1f", scale: float = 1.0) -> str:
    number = _float(value)
    return _NA if number is None else format(number * scale, spec)


def _int(value: Any) -> str:
    number = _float(value)
    return _NA if number is None else str(int(number))


def _fixed(value: float, digits: int = 4) -> str:
    """Fixed-point text without a misleading "-0.0000" for values that round to zero."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def _pct(part: float, whole: float) -> str:
    return _NA if whole <= 0 else f"{100.0 * part / whole:.1f} %"


def _png_size(png: bytes) -> tuple[int, int]:
    if png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) >= 24:
        return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    return 0, 0


def _img(data: bytes, alt: str, css_class: str = "figure", mime: str = "image/png") -> str:
    width, height = _png_size(data) if mime == "image/png" else (0, 0)
    size = f' width="{width}" height="{height}"' if width and height else ""
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img class="{css_class}" alt="{_e(alt)}"{size} src="data:{mime};base64,{encoded}">'


_NUMERIC = re.compile(r"^(n/a|[-+]?\d[\d.,e+-]*( ?%| \(.*\))?)$")


def _td(cell: str, raw: bool) -> str:
    """A table cell; numbers are right-aligned, text left. Escaped unless ``raw`` (the caller escaped it)."""
    numeric = ' class="n"' if _NUMERIC.match(cell) else ""
    return f"<td{numeric}>{cell if raw else _e(cell)}</td>"


def _table(headers: Sequence[str], rows: Iterable[Sequence[str]], table_id: str = "", raw: bool = False) -> str:
    """An HTML table; cells are escaped unless ``raw`` (then the caller has escaped them)."""
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = "".join(_td(c, raw) for c in row)
        body.append(f"<tr>{cells}</tr>")
    ident = f' id="{_e(table_id)}"' if table_id else ""
    return f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _na(what: str) -> str:
    return f'<p class="na">{_e(what)}: {NOT_AVAILABLE}.</p>'


def _chip(colour: str) -> str:
    return f'<span class="chip" style="background:{colour}"></span>'


def _column(samples: pd.DataFrame, name: str, dtype: Any = float) -> np.ndarray | None:
    if name not in samples.columns:
        return None
    if dtype is float:
        return pd.to_numeric(samples[name], errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    return samples[name].to_numpy(dtype=object)


def _quantiles(values: np.ndarray) -> tuple[int, float | None, float | None, float | None]:
    values = values[np.isfinite(values)]
    if not values.size:
        return 0, None, None, None
    median, p95 = np.percentile(values, [50.0, 95.0])
    return int(values.size), float(median), float(p95), float(values.max())


# ----------------------------------------------------------------------------------------------------------
# what every section shares


@dataclass
class _Context:
    samples: pd.DataFrame
    summary: Mapping[str, Any]
    recordings: list[str]  # sorted union of summary's and samples' recordings
    rec: np.ndarray  # samples' recording column, as str
    status: np.ndarray  # samples' status column, as str
    statuses: list[str]  # STATUSES, then any unknown status seen
    counts: pd.DataFrame  # recording x status frame counts (from samples)
    gate_mm: float | None
    findings: list[str] = field(default_factory=list)  # problems the report itself found
    figures: int = 0

    @property
    def recordings_with_frames(self) -> list[str]:
        totals = self.counts.sum(axis=1)
        return [name for name in self.recordings if totals.loc[name] > 0]

    def summary_recording(self, name: str) -> Mapping[str, Any]:
        entry = _get(self.summary, "recordings", name)
        return entry if isinstance(entry, Mapping) else {}

    def figure(self, png: bytes, alt: str) -> str:
        self.figures += 1
        return _img(png, alt)

    def figure_file(self, path: Path, mime: str) -> str:
        self.figures += 1
        return _img(path.read_bytes(), path.name, mime=mime)


def _text_column(samples: pd.DataFrame, name: str, n: int) -> np.ndarray:
    """A string column as str values; missing values (or a missing column) read "(missing)"."""
    if name not in samples.columns:
        return np.full(n, "(missing)", dtype=object)
    column = samples[name]
    return column.astype(str).where(column.notna(), "(missing)").to_numpy(dtype=object)


def _context(samples: pd.DataFrame | None, summary: Mapping[str, Any] | None) -> _Context:
    samples = samples if samples is not None else pd.DataFrame()
    summary = summary if isinstance(summary, Mapping) else {}
    n = len(samples)
    rec = _text_column(samples, "recording", n)
    status = _text_column(samples, "status", n)
    unknown = sorted(set(status.tolist()) - set(STATUSES))
    statuses = [*STATUSES, *unknown]
    summary_recs = _get(summary, "recordings")
    names = set(summary_recs) if isinstance(summary_recs, Mapping) else set()
    recordings = sorted({str(r) for r in names} | set(rec.tolist()))
    counts = (
        pd.crosstab(pd.Series(rec, name="recording"), pd.Series(status, name="status"))
        .reindex(index=recordings, columns=statuses, fill_value=0)
        .astype(int)
    )
    allow_rmse = _float(_get(summary, "params", "gate", "allow_rmse"))
    ctx = _Context(
        samples=samples,
        summary=summary,
        recordings=recordings,
        rec=rec,
        status=status,
        statuses=statuses,
        counts=counts,
        gate_mm=None if allow_rmse is None else allow_rmse * 1000.0,
    )
    if unknown:
        ctx.findings.append(f"samples have unknown status values {unknown}")
    return ctx


# ----------------------------------------------------------------------------------------------------------
# sections


def _section(ident: str, body: str) -> str:
    number = [s[0] for s in SECTIONS].index(ident) + 1
    title = dict(SECTIONS)[ident]
    return f'<section id="{ident}"><h2>{number}. {_e(title)}</h2>\n{body}\n</section>\n'


def _inventory(ctx: _Context) -> str:
    if not ctx.recordings:
        return _section("inventory", _na("Recordings"))
    rows = []
    details = []
    for name in ctx.recordings:
        entry = ctx.summary_recording(name)
        inventory = _get(entry, "inventory")
        ok = _get(entry, "ok")
        state = "read" if ok is True else ("FAILED" if ok is False else _NA)
        size = _float(_get(inventory, "size_bytes"))
        rows.append(
            [
                _e(name),
                _e(_get(entry, "format") or _NA),
                f'<span class="{"bad" if ok is False else ""}">{_e(state)}</span>',
                _e(_fmt(_get(inventory, "duration_s"), ".1f")),
                _e(_NA if size is None else f"{size / 1e6:.1f}"),
                _e(int(ctx.counts.loc[name].sum())),
                f"<code>{_e(_get(entry, 'path') or _NA)}</code>",
            ]
        )
        topics = _get(inventory, "topics")
        if isinstance(topics, list) and topics:
            topic_rows = [
                [
                    str(_get(t, "name") or _NA),
                    str(_get(t, "type") or _NA),
                    _int(_get(t, "count")),
                    _fmt(_get(t, "median_rate_hz"), ".2f"),
                ]
                for t in topics
            ]
            table = _table(["topic", "type", "messages", "median rate (Hz)"], topic_rows)
        else:
            table = _na("Topics")
        is_open = " open" if len(ctx.recordings) <= 3 else ""
        details.append(f"<details{is_open}><summary>Topics of <b>{_e(name)}</b></summary>{table}</details>")
    overview = _table(
        ["recording", "format", "state", "duration (s)", "size (MB)", "frames", "path"],
        rows,
        "inventory-table",
        True,
    )
    return _section("inventory", overview + "\n" + "\n".join(details))


def _status_counts(ctx: _Context) -> str:
    if not len(ctx.samples) or "status" not in ctx.samples:
        return _section("status-counts", _na("Frame status counts (samples are empty)"))
    counts = ctx.counts
    labels = ["all recordings", *counts.index]
    matrix = np.vstack([counts.to_numpy().sum(axis=0, keepdims=True), counts.to_numpy()]).astype(float)
    totals = matrix.sum(axis=1)
    shares = np.divide(matrix, totals[:, None], out=np.zeros_like(matrix), where=totals[:, None] > 0)
    figure = ctx.figure(status_bars_png(shares, labels, ctx.statuses, totals), "frame status share per recording")
    accepted_col = ctx.statuses.index("accepted")
    head = "".join(f"<th>{_chip(status_colour(s))}{_e(s)}</th>" for s in ctx.statuses)
    body = []
    for label, row, total in zip(labels, matrix, totals, strict=True):
        is_total = label == "all recordings"
        cells = "".join(
            f'<td class="n" data-status="{_e(s)}">{int(v)}</td>' for s, v in zip(ctx.statuses, row, strict=True)
        )
        attr = ' class="total"' if is_total else f' data-recording="{_e(label)}"'
        body.append(
            f'<tr{attr}><td>{_e(label)}</td>{cells}<td class="n" data-status="total">{int(total)}</td>'
            f'<td class="n">{_e(_pct(row[accepted_col], total))}</td></tr>'
        )
    table = (
        f'<table id="status-table"><thead><tr><th>recording</th>{head}<th>total</th><th>accepted</th></tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )
    self_check = _summary_count_mismatches(ctx)
    ctx.findings.extend(self_check)
    return _section("status-counts", figure + table)


def _summary_count_mismatches(ctx: _Context) -> list[str]:
    """Per recording, the summary's status counts must equal what samples.parquet holds."""
    problems = []
    for name in ctx.recordings:
        entry = ctx.summary_recording(name)
        reported = _get(entry, "counts")
        if not isinstance(reported, Mapping):
            continue
        actual = ctx.counts.loc[name]
        differ = [
            f"{s} {int(_float(reported.get(s)) or 0)} vs {int(actual.get(s, 0))}"
            for s in ctx.statuses
            if int(_float(reported.get(s)) or 0) != int(actual.get(s, 0))
        ]
        if differ:
            problems.append(f"{name}: summary counts differ from samples.parquet ({', '.join(differ)})")
    return problems


def _rmse(ctx: _Context) -> str:
    rmse = _column(ctx.samples, "rmse")
    gate_text = f"gate allow_rmse = {ctx.gate_mm:g} mm" if ctx.gate_mm is not None else f"gate: {NOT_AVAILABLE}"
    if rmse is None or not np.isfinite(rmse).any():
        return _section("rmse", f"<p>{_e(gate_text)}.</p>" + _na("RMSE values"))
    rmse_mm = rmse * 1000.0
    finite = np.isfinite(rmse_mm)
    by_status = {s: rmse_mm[finite & (ctx.status == s)] for s in ctx.statuses}
    by_status = {s: v for s, v in by_status.items() if v.size}
    figure = ctx.figure(rmse_histogram_png(by_status, ctx.gate_mm), "RMSE histogram with the gate")
    rows = []
    for name in ctx.recordings_with_frames:
        values = rmse_mm[finite & (ctx.rec == name)]
        n, median, p95, largest = _quantiles(values)
        above = int(np.count_nonzero(values > ctx.gate_mm)) if ctx.gate_mm is not None else None
        rows.append(
            [
                name,
                str(n),
                _fmt(median, ".2f"),
                _fmt(p95, ".2f"),
                _fmt(largest, ".1f"),
                _NA if above is None else f"{above} ({_pct(above, n)})",
            ]
        )
    table = _table(["recording", "frames with RMSE", "median (mm)", "p95 (mm)", "max (mm)", "above gate"], rows)
    note = (
        "<p>RMSE = sqrt((dx² + dy² + dz²) / 3) between the FK and the camera-derived LED position, for frames that "
        f"reached the gate; {_e(gate_text)} (dashed line).</p>"
    )
    return _section("rmse", note + figure + table)


def _workspace(ctx: _Context) -> str:
    names = ("end_effector_x", "end_effector_y", "end_effector_z")
    columns = [_column(ctx.samples, n) for n in names]
    if any(c is None for c in columns) or not len(ctx.samples):
        return _section("workspace", _na("FK positions (end_effector_x/y/z)"))
    xyz = np.column_stack(columns)
    accepted = ctx.status == "accepted"
    split_col = _column(ctx.samples, "split", object)
    split = split_col if split_col is not None else np.full(len(ctx.samples), None, dtype=object)
    split = np.array([s if isinstance(s, str) else None for s in split], dtype=object)
    finite = np.isfinite(xyz).all(axis=1)
    parts = [
        f"<p>Tool (LED) positions from forward kinematics, world frame. {int(np.count_nonzero(~finite))} frames "
        "without FK (no joint state) are not drawn.</p>"
    ]
    if finite.any():
        parts.append(ctx.figure(workspace_png(xyz, accepted, split), "workspace coverage projections"))
    trajectory = _column(ctx.samples, "trajectory_id")
    rows = []
    total_accepted = int(np.count_nonzero(accepted))
    for name in (*SPLITS, None):
        mask = accepted & (split == name) if name else accepted & np.array([s is None for s in split], dtype=bool)
        count = int(np.count_nonzero(mask))
        if name is None and count == 0:
            continue
        if trajectory is not None:
            pairs = {(r, t) for r, t in zip(ctx.rec[mask], trajectory[mask], strict=True) if np.isfinite(t)}
            trajectories = str(len(pairs))
        else:
            trajectories = _NA
        ranges = []
        for k in range(3):
            values = xyz[mask, k]
            values = values[np.isfinite(values)]
            ranges.append(f"{values.min():.3f} … {values.max():.3f}" if values.size else _NA)
        colour = SPLIT_COLOURS.get(name, NO_SPLIT_COLOUR) if name else NO_SPLIT_COLOUR
        rows.append(
            [
                _chip(colour) + _e(name or "accepted, no split"),
                _e(count),
                _e(_pct(count, total_accepted)),
                _e(trajectories),
                _e(len(set(ctx.rec[mask].tolist()))),
                *(_e(r) for r in ranges),
            ]
        )
        if name and count == 0 and total_accepted:
            ctx.findings.append(f"split {name} is empty")
        if name is None and count:
            ctx.findings.append(f"{count} accepted frames have no split")
    wrong = int(np.count_nonzero(~accepted & np.array([s is not None for s in split], dtype=bool)))
    if wrong:
        ctx.findings.append(f"{wrong} frames that are not accepted carry a split")
    parts.append(
        _table(
            ["split", "frames", "share", "trajectories", "recordings", "x (m)", "y (m)", "z (m)"],
            rows,
            "split-table",
            raw=True,
        )
    )
    return _section("workspace", "\n".join(parts))


def _joints(ctx: _Context) -> str:
    present = [j for j in JOINTS if j in ctx.samples.columns]
    accepted = ctx.status == "accepted"
    if not present or not accepted.any():
        return _section("joints", _na("Joint ranges over accepted frames"))
    joints = np.column_stack([_column(ctx.samples, j) for j in present])[accepted]
    rows = []
    constant = []
    for k, name in enumerate(present):
        values = joints[:, k]
        values = values[np.isfinite(values)]
        if not values.size:
            constant.append(False)
            rows.append([_e(name), _NA, _NA, _NA, _NA, '<span class="bad">no values</span>'])
            continue
        std = float(values.std())
        is_constant = std < CONSTANT_JOINT_STD_RAD
        constant.append(is_constant)
        if is_constant:
            verdict = f'<span class="bad">WARNING: (near-)constant, std {std:.2g} rad</span>'
            ctx.findings.append(
                f"{name} is (near-)constant over accepted frames (std {std:.2g} rad < {CONSTANT_JOINT_STD_RAD:g}): "
                "a model cannot learn it and a scaler fitted on it divides by almost zero"
            )
        else:
            verdict = "OK"
        span = float(values.max() - values.min())
        rows.append(
            [
                _e(name),
                _fixed(float(values.min())),
                _fixed(float(values.max())),
                f"{span:.4f} ({math.degrees(span):.1f}°)",
                f"{std:.4g}",
                verdict,
            ]
        )
    figure = ctx.figure(joint_histograms_png(joints, present, constant), "joint histograms over accepted frames")
    missing = [j for j in JOINTS if j not in present]
    note = f"<p>Over {int(accepted.sum())} accepted frames.</p>"
    if missing:
        note += _na(f"Columns {', '.join(missing)}")
    table = _table(["joint", "min (rad)", "max (rad)", "range", "std (rad)", "check"], rows, "joint-table", raw=True)
    return _section("joints", note + table + figure)


def _is_histogram(edges: np.ndarray, counts: np.ndarray) -> bool:
    shaped = edges.ndim == 1 and counts.ndim == 1 and counts.size > 0 and edges.size == counts.size + 1
    return shaped and bool(np.isfinite(edges).all() and np.isfinite(counts).all() and (np.diff(edges) > 0).all())


def _sync(ctx: _Context) -> str:
    hists: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    counter_rows = []
    latency_rows = []
    for name in ctx.recordings:
        sync = _get(ctx.summary_recording(name), "sync")
        if not isinstance(sync, Mapping):
            continue
        counter_rows.append(
            [name]
            + [_int(_get(sync, k)) for k in ("depth_paired", "depth_missing", "joint_gaps")]
            + [_int(_get(sync, k)) for k in ("duplicate_stamps", "backward_stamps")]
        )
        latency = _get(sync, "latency_ms")
        for topic, stats in latency.items() if isinstance(latency, Mapping) else ():
            latency_rows.append([name, str(topic)] + [_fmt(_get(stats, k), ".1f") for k in ("median", "p95", "max")])
            edges = np.asarray(_get(stats, "hist", "edges") or [], dtype=float)
            counts = np.asarray(_get(stats, "hist", "counts") or [], dtype=float)
            if _is_histogram(edges, counts):
                hists.setdefault(str(topic), {})[name] = (edges, counts)
    if not counter_rows:
        return _section("sync", _na("Sync figures (summary has no sync section)"))
    parts = [
        "<p>Latency = log time − header stamp: how late each message reached the recorder.</p>",
    ]
    if hists:
        parts.append(ctx.figure(latency_histograms_png(hists), "latency histograms per topic"))
    else:
        parts.append(_na("Latency histograms"))
    parts.append(
        _table(["recording", "topic", "median (ms)", "p95 (ms)", "max (ms)"], latency_rows)
        if latency_rows
        else _na("Latency statistics")
    )
    parts.append(
        _table(
            [
                "recording",
                "depth paired",
                "depth missing",
                "joint gaps",
                "duplicate stamps",
                "backward stamps",
            ],
            counter_rows,
            "sync-table",
        )
    )
    return _section("sync", "\n".join(parts))


def _detection(ctx: _Context) -> str:
    confidence = _column(ctx.samples, "led_confidence")
    if confidence is None or not len(ctx.samples):
        return _section("detection", _na("Detection confidence (led_confidence)"))
    found = ctx.status != "led_not_found"
    finite = np.isfinite(confidence)
    min_confidence = _float(_get(ctx.summary, "params", "detect", "min_confidence"))
    groups = {"LED found": confidence[finite & found], "led_not_found": confidence[finite & ~found]}
    colours = {"LED found": STATUS_COLOURS["accepted"], "led_not_found": STATUS_COLOURS["led_not_found"]}
    parts = []
    if finite.any():
        parts.append(
            ctx.figure(
                value_histogram_png(
                    groups,
                    colours,
                    "detector confidence",
                    marker=min_confidence,
                    marker_label=f"min_confidence {min_confidence:g}" if min_confidence is not None else "",
                    upper=1.0,
                ),
                "detection confidence histogram",
            )
        )
    else:
        parts.append(_na("Confidence values"))
    rows = []
    for name in ctx.recordings_with_frames:
        mine = ctx.rec == name
        frames = int(np.count_nonzero(mine))
        hits = int(np.count_nonzero(mine & found))
        _, median, _, _ = _quantiles(confidence[mine & found])
        rows.append([name, str(frames), str(hits), _pct(hits, frames), _fmt(median, ".3f")])
    parts.append(
        _table(
            ["recording", "frames", "LED found", "found rate", "median confidence (found)"],
            rows,
            "detection-table",
        )
    )
    return _section("detection", "\n".join(parts))


def _online(ctx: _Context) -> str:
    distance = _column(ctx.samples, "online_distance_m")
    if distance is None or not np.isfinite(distance).any():
        return _section("online", _na("Online node positions (online_distance_m)"))
    distance_mm = distance * 1000.0
    finite = np.isfinite(distance_mm)
    upper = float(np.percentile(distance_mm[finite], 99.0)) * 1.05
    figure = ctx.figure(
        value_histogram_png(
            {"frames": distance_mm[finite]},
            {"frames": "#4477AA"},
            "distance offline − online LED position (mm)",
            upper=upper,
            unit="mm",
        ),
        "online vs offline distance histogram",
    )
    rows = []
    for name in ctx.recordings_with_frames:
        n, median, p95, largest = _quantiles(distance_mm[ctx.rec == name])
        rows.append([name, str(n), _fmt(median, ".1f"), _fmt(p95, ".1f"), _fmt(largest, ".1f")])
    note = (
        "<p>Distance between this pipeline's camera-derived LED position and the online node's "
        "/camera/deprojection_position at the same stamp.</p>"
    )
    table = _table(["recording", "n", "median (mm)", "p95 (mm)", "max (mm)"], rows, "online-table")
    return _section("online", note + figure + table)


def _shown_crops(
    ctx: _Context, crops: Mapping[tuple[str, int], np.ndarray], lookup: Mapping[tuple[str, int], int]
) -> list[tuple[str, int]]:
    """At most CONTACT_SHEET_PER_STATUS crops per status (chosen as select_contact_sheet_frames would), sorted."""
    keys = sorted(crops)
    known = [k for k in keys if k in lookup]
    rows = pd.DataFrame(
        {
            "recording": [k[0] for k in known],
            "frame_index": [k[1] for k in known],
            "status": [ctx.status[lookup[k]] for k in known],
        }
    )
    shown = select_contact_sheet_frames(rows, per_status=CONTACT_SHEET_PER_STATUS)
    unknown = [k for k in keys if k not in lookup][:CONTACT_SHEET_PER_STATUS]
    return sorted(shown) + unknown


def _contact_sheet(ctx: _Context, crops: Mapping[tuple[str, int], np.ndarray] | None) -> str:
    if not crops:
        return _section("contact-sheet", _na("Image crops"))
    crops = {(str(k[0]), int(k[1])): v for k, v in crops.items()}
    lookup: dict[tuple[str, int], int] = {}
    if "frame_index" in ctx.samples.columns:
        frames = pd.to_numeric(ctx.samples["frame_index"], errors="coerce").to_numpy(dtype=float, na_value=-1)
        lookup = {(r, int(f)): i for i, (r, f) in enumerate(zip(ctx.rec, frames, strict=True))}
    rmse = _column(ctx.samples, "rmse")
    led_u = _column(ctx.samples, "led_u")
    groups: dict[str, list[str]] = {}
    for key in _shown_crops(ctx, crops, lookup):
        recording, frame = str(key[0]), int(key[1])
        row = lookup.get((recording, frame))
        status = str(ctx.status[row]) if row is not None else "not in samples"
        detected = row is not None and led_u is not None and bool(np.isfinite(led_u[row]))
        rmse_text = ""
        if row is not None and rmse is not None and np.isfinite(rmse[row]):
            rmse_text = f" · {rmse[row] * 1000.0:.1f} mm"
        image = _img(crop_png(crops[key], mark_centre=detected), f"{recording} frame {frame}", "crop")
        caption = f"{_e(recording)} · frame {frame}<br><b>{_e(status)}</b>{_e(rmse_text)}"
        groups.setdefault(status, []).append(
            f'<figure class="tile" style="border-color:{status_colour(status)}">{image}'
            f"<figcaption>{caption}</figcaption></figure>"
        )
    order = [s for s in ctx.statuses if s in groups] + [s for s in groups if s not in ctx.statuses]
    parts = [
        "<p>What the detector saw: crops centred on the detection (cyan cross) or on the image centre when no "
        "LED was found, a deterministic sample per status.</p>"
    ]
    available: dict[str, int] = {}
    for key in crops:
        row = lookup.get(key)
        name = str(ctx.status[row]) if row is not None else "not in samples"
        available[name] = available.get(name, 0) + 1
    for status in order:
        shown, given = len(groups[status]), available.get(status, 0)
        count = f"{shown}" if shown == given else f"{shown} of {given} crops"
        parts.append(
            f'<h3>{_chip(status_colour(status))}{_e(status)} <span class="muted">({count})</span></h3>'
            f'<div class="sheet">{"".join(groups[status])}</div>'
        )
    return _section("contact-sheet", "\n".join(parts))


def _flatten(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, Mapping):
        for key, inner in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), inner, out)
    elif isinstance(value, list | tuple):
        number_list = all(_float(v) is not None for v in value)
        text = ", ".join(_fmt(v, ".4g") for v in value) if number_list else ", ".join(str(v) for v in value)
        out.append((prefix, f"[{text}]"))
    else:
        number = _float(value)
        out.append(
            (
                prefix,
                format(number, ".6g") if number is not None and not isinstance(value, int) else str(value),
            )
        )


_IMAGE_TYPES = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def _model(ctx: _Context, metrics: Mapping[str, Any] | None, model_figures: Sequence[Path]) -> str:
    metrics = metrics if metrics is not None else _get(ctx.summary, "metrics")
    parts = []
    if isinstance(metrics, Mapping) and metrics:
        rows: list[tuple[str, str]] = []
        _flatten("", metrics, rows)
        parts.append(_table(["metric", "value"], rows, "metrics-table"))
    else:
        parts.append(_na("Model metrics (no model trained)"))
    for path in model_figures:
        path = Path(path)
        mime = _IMAGE_TYPES.get(path.suffix.lower())
        if mime is None or not path.is_file():
            parts.append(_na(f"Evaluation figure {path.name}"))
            continue
        parts.append(f"<figure>{ctx.figure_file(path, mime)}<figcaption>{_e(path.name)}</figcaption></figure>")
    return _section("model", "\n".join(parts))


def _problems(ctx: _Context) -> tuple[str, int, int]:
    """The Problems section, the number of problems listed, and how many of them the pipeline reported."""
    failed = []
    per_recording = []
    for name in ctx.recordings:
        entry = ctx.summary_recording(name)
        if _get(entry, "ok") is False:
            failed.append(f"<li><b>{_e(name)}</b> failed: {_e(_get(entry, 'error') or 'no error given')}</li>")
        for problem in _get(entry, "problems") or []:
            per_recording.append(f"<li><b>{_e(name)}</b>: {_e(problem)}</li>")
    dataset = [f"<li>{_e(p)}</li>" for p in (_get(ctx.summary, "problems") or [])]
    found = [f"<li>{_e(p)}</li>" for p in ctx.findings]
    total = len(failed) + len(per_recording) + len(dataset) + len(found)
    if not total:
        return _section("problems", '<p class="good">No problems reported.</p>'), 0, 0
    parts = []
    for title, items in (
        ("Failed recordings", failed),
        ("Per recording", per_recording),
        ("Dataset", dataset),
        ("Found by this report", found),
    ):
        if items:
            parts.append(f'<h3>{_e(title)} ({len(items)})</h3><ul class="problems">{"".join(items)}</ul>')
    return _section("problems", "\n".join(parts)), total, len(per_recording) + len(dataset)


def _verdict(ctx: _Context, problem_count: int, pipeline_problems: int) -> str:
    frames = len(ctx.samples)
    accepted = int(np.count_nonzero(ctx.status == "accepted"))
    failed = [n for n in ctx.recordings if _get(ctx.summary_recording(n), "ok") is False]
    reasons = []
    if not ctx.summary:
        reasons.append("qa/summary.json is not available: inventory, sync and reader problems were not checked")
    if failed:
        reasons.append(f"{len(failed)} of {len(ctx.recordings)} recordings failed: {', '.join(failed)}")
    if frames and not accepted:
        reasons.append("no frame was accepted")
    if not frames:
        reasons.append("no frames at all")
    if pipeline_problems:
        plural = "s" if pipeline_problems != 1 else ""
        reasons.append(f"{pipeline_problems} problem{plural} reported by the pipeline (see Problems)")
    reasons.extend(ctx.findings)
    ok = not reasons
    badge = '<span class="badge ok">OK</span>' if ok else '<span class="badge attention">NEEDS ATTENTION</span>'
    if ok:
        why = (
            f"<p>All {len(ctx.recordings)} recordings were read, {_pct(accepted, frames)} of frames accepted, "
            "no problems reported.</p>"
        )
    else:
        why = '<ul class="why">' + "".join(f"<li>{_e(r)}</li>" for r in reasons) + "</ul>"
    version = _get(ctx.summary, "armpipe_version")
    gate = _get(ctx.summary, "params", "gate")
    x_range = _float(_get(gate, "x_range"))
    facts = [
        ("recordings", len(ctx.recordings), "total-recordings"),
        ("frames", frames, "total-frames"),
        ("accepted", f"{accepted} ({_pct(accepted, frames)})", "total-accepted"),
        ("failed recordings", len(failed), "total-failed"),
        ("problems", problem_count, "total-problems"),
    ]
    cells = "".join(f'<div class="fact"><dt>{_e(k)}</dt><dd id="{i}">{_e(v)}</dd></div>' for k, v, i in facts)
    params = (
        f"gate allow_rmse {_fmt(ctx.gate_mm, 'g')} mm, x_range {_fmt(x_range, 'g')} m"
        if gate is not None
        else f"gate parameters {NOT_AVAILABLE}"
    )
    body = (
        f'<div class="verdict {"ok" if ok else "attention"}">{badge}{why}</div>'
        f'<dl class="facts">{cells}</dl>'
        f'<p class="muted">armpipe {_e(version or NOT_AVAILABLE)} · {_e(params)}</p>'
    )
    return _section("verdict", body)


# ----------------------------------------------------------------------------------------------------------
# the page

_CSS = """
body{font:14px/1.45 "DejaVu Sans",Helvetica,Arial,sans-serif;color:#222;margin:0 auto;max-width:1140px;
padding:0 16px 48px}
h1{font-size:24px;margin:18px 0 4px}h2{font-size:19px;border-bottom:2px solid #ddd;padding-bottom:3px;
margin-top:34px}h3{font-size:15px;margin:16px 0 6px}
nav{font-size:12px;color:#555;margin-bottom:8px}nav a{color:#1f5a96;margin-right:10px;text-decoration:none}
table{border-collapse:collapse;margin:8px 0 12px;font-size:12.5px}
th,td{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.n{text-align:right;font-variant-numeric:tabular-nums}
tr.total td{font-weight:bold;background:#fafafa}
code{font-size:11.5px;color:#555;word-break:break-all}
img.figure{display:block;max-width:100%;height:auto;margin:8px 0}
.chip{display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:5px;vertical-align:baseline}
.verdict{border-radius:6px;padding:10px 16px;margin:8px 0}
.verdict.ok{background:#e8f5ee;border:2px solid #009E73}.verdict.attention{background:#fdf0e6;
border:2px solid #D55E00}
.badge{display:inline-block;font-weight:bold;font-size:20px;padding:2px 12px;border-radius:4px;color:#fff}
.badge.ok{background:#009E73}.badge.attention{background:#D55E00}
.why{margin:6px 0 0;padding-left:22px}
.facts{display:flex;flex-wrap:wrap;gap:10px;margin:10px 0}
.fact{border:1px solid #ddd;border-radius:6px;padding:6px 14px;min-width:120px}
.fact dt{font-size:12px;color:#666}.fact dd{margin:0;font-size:20px;font-weight:bold}
.bad{color:#CC3311;font-weight:bold}.good{color:#00734f;font-weight:bold}.muted{color:#777;font-size:12px}
.na{color:#888;font-style:italic}
.sheet{display:flex;flex-wrap:wrap;gap:8px}
.tile{margin:0;border:3px solid #ccc;border-radius:4px;padding:2px;width:150px;background:#fafafa}
.tile img{display:block;width:144px;height:auto;image-rendering:pixelated;background:#000}
.tile figcaption{font-size:10.5px;line-height:1.3;overflow-wrap:anywhere}
figure{margin:10px 0}figcaption{font-size:12px;color:#555}
.problems li{margin:2px 0}
details{margin:4px 0}summary{cursor:pointer}
@media print{nav{display:none}section{break-inside:avoid-page}}
"""
# Records how many images decoded; the page reads the same without it.
_SCRIPT = (
    'window.addEventListener("load",function(){var n=0,a=document.images;'
    "for(var i=0;i<a.length;i++){if(a[i].complete&&a[i].naturalWidth>0){n++;}}"
    'document.body.setAttribute("data-images-total",String(a.length));'
    'document.body.setAttribute("data-images-loaded",String(n));});'
)
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"


def build_report(
    samples: pd.DataFrame | None,
    summary: Mapping[str, Any] | None,
    crops: Mapping[tuple[str, int], np.ndarray] | None = None,
    metrics: Mapping[str, Any] | None = None,
    model_figures: Sequence[Path] = (),
) -> str:
    """The QA report as one self-contained HTML string (see the module docstring)."""
    ctx = _context(samples, summary)
    body = [
        _inventory(ctx),
        _status_counts(ctx),
        _rmse(ctx),
        _workspace(ctx),
        _joints(ctx),
        _sync(ctx),
        _detection(ctx),
        _online(ctx),
        _contact_sheet(ctx, crops),
        _model(ctx, metrics, model_figures),
    ]
    problems, problem_count, pipeline_problems = _problems(ctx)
    verdict = _verdict(ctx, problem_count, pipeline_problems)
    nav = "".join(f'<a href="#{i}">{_e(t)}</a>' for i, t in SECTIONS)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        "<title>armpipe dataset QA report</title>\n"
        f"<style>{_CSS}</style>\n<script>{_SCRIPT}</script>\n</head>\n"
        f'<body data-figures="{ctx.figures}">\n<header><h1>armpipe dataset QA report</h1><nav>{nav}</nav></header>\n'
        f"{verdict}{''.join(body)}{problems}"
        "</body>\n</html>\n"
    )


def write_report(
    path: Path,
    samples: pd.DataFrame | None,
    summary: Mapping[str, Any] | None,
    crops: Mapping[tuple[str, int], np.ndarray] | None = None,
    metrics: Mapping[str, Any] | None = None,
    model_figures: Sequence[Path] = (),
) -> Path:
    """Build the report and write it atomically to ``path`` (qa/report.html)."""
    return write_text_atomic(path, build_report(samples, summary, crops, metrics, model_figures))


# ----------------------------------------------------------------------------------------------------------
# contact-sheet sampling and cropping (used by the stage that has the images)


def select_contact_sheet_frames(samples: pd.DataFrame, per_status: int = 8, seed: int = 0) -> list[tuple[str, int]]:
    """Which frames to crop: up to ``per_status`` frames of each status, in STATUSES order.

    Deterministic for a given seed and independent of the row order of ``samples``. Within a status the pick is
    spread over recordings (round-robin over sorted recordings, a seeded shuffle within each), so one long
    recording does not fill the sheet.
    """
    if per_status < 0:
        raise DataError(f"per_status must be >= 0, got {per_status}")
    if not len(samples) or not {"recording", "frame_index", "status"} <= set(samples.columns):
        return []
    table = pd.DataFrame(
        {
            "recording": samples["recording"].astype(str).to_numpy(),
            "frame_index": pd.to_numeric(samples["frame_index"]).to_numpy(dtype=np.int64),
            "status": samples["status"].astype(str).to_numpy(),
        }
    ).sort_values(["recording", "frame_index"], kind="stable")
    statuses = [*STATUSES, *sorted(set(table["status"]) - set(STATUSES))]
    picked: list[tuple[str, int]] = []
    for index, status in enumerate(statuses):
        rng = np.random.default_rng([seed, index])
        of_status = table[table["status"] == status]
        queues = []
        for recording, group in of_status.groupby("recording", sort=True):
            frames = group["frame_index"].to_numpy()
            queues.append((str(recording), frames[rng.permutation(frames.size)]))
        chosen: list[tuple[str, int]] = []
        depth = 0
        while len(chosen) < per_status and any(depth < q[1].size for q in queues):
            for recording, frames in queues:
                if depth < frames.size and len(chosen) < per_status:
                    chosen.append((recording, int(frames[depth])))
            depth += 1
        picked.extend(sorted(chosen))
    return picked


def crop_from_image(image: np.ndarray, led_u_px: float, led_v_px: float, size_px: int = 48) -> np.ndarray:
    """A ``size_px`` square crop whose centre pixel is the LED (or the image centre when u/v are NaN).

    Pixels outside the image are black, so the centre is always the detection; the report draws its cross there.
    """
    rgb = rgb_from_crop(image)
    height, width = rgb.shape[:2]
    if size_px < 1:
        raise DataError(f"crop size must be >= 1 px, got {size_px}")
    if math.isfinite(led_u_px) and math.isfinite(led_v_px):
        cu, cv = round(led_u_px), round(led_v_px)
    else:
        cu, cv = width // 2, height // 2
    half = size_px // 2
    out = np.zeros((size_px, size_px, 3), dtype=np.uint8)
    top, left = cv - half, cu - half
    src_top, src_left = max(top, 0), max(left, 0)
    src_bottom, src_right = min(top + size_px, height), min(left + size_px, width)
    if src_bottom > src_top and src_right > src_left:
        out[src_top - top : src_bottom - top, src_left - left : src_right - left] = rgb[
            src_top:src_bottom, src_left:src_right
        ]
    return out


__all__ = [
    "CONSTANT_JOINT_STD_RAD",
    "CONTACT_SHEET_PER_STATUS",
    "SECTIONS",
    "build_report",
    "crop_from_image",
    "select_contact_sheet_frames",
    "write_report",
]
