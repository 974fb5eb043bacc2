"""The page: verdict, problems, and the whole report rendered from the package's Jinja2 templates.

The HTML is self-contained (figures as base64 PNG, CSS inline) and loads nothing: its Content-Security-Policy
allows only data: images, and the one stylesheet and the one script by their SHA-256 hashes (no
'unsafe-inline'). The script only records on ``<body>`` how many images decoded (for the headless-browser
test); the page reads the same without it. Same inputs give byte-identical HTML (no timestamps).
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import os
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import jinja2
import jinja2.bccache
import markupsafe
import numpy as np

from pipeline.io.atomic import write_text_atomic
from pipeline.io.frame import notnull
from pipeline.io.summary import BatchSummary
from pipeline.report import contact, model, sections
from pipeline.report.checks import consistency_reasons, joint_gap_notes, qa_reasons, sample_stats
from pipeline.report.common import NOT_AVAILABLE, Block, Cell, Row, Section, Table, fmt, num, pct, plural, status_class
from pipeline.report.context import Context, build_context
from pipeline.report.figures import NO_SPLIT_COLOUR, SPLIT_COLOURS, STATUS_COLOURS, UNKNOWN_STATUS_COLOUR
from pipeline.report.qa import QaParams, Reason

_CSS_BASE = """
*{box-sizing:border-box}
body{font:14px/1.45 "DejaVu Sans",Helvetica,Arial,sans-serif;color:#222;margin:0 auto;max-width:1180px;
padding:0 16px 48px}
h1{font-size:24px;margin:18px 0 4px}h2{font-size:19px;border-bottom:2px solid #ddd;padding-bottom:3px;
margin-top:34px}h3{font-size:15px;margin:16px 0 6px}
nav{font-size:12px;color:#555;margin-bottom:8px;line-height:1.9}nav a{color:#1f5a96;margin-right:10px;
text-decoration:none;white-space:nowrap}
.table-box{max-width:100%;overflow-x:auto;margin:8px 0 12px}
table{border-collapse:collapse;font-size:12.5px;max-width:100%}
th,td{border:1px solid #ddd;padding:3px 7px;text-align:left;vertical-align:top;overflow-wrap:anywhere}
th{background:#f3f3f3;font-weight:bold;overflow-wrap:normal}td.n{text-align:right;font-variant-numeric:tabular-nums;
overflow-wrap:normal}
tr.total td{font-weight:bold;background:#fafafa}
code{font-size:11.5px;color:#555;word-break:break-all}
.num{white-space:nowrap}
img.figure{display:block;max-width:100%;height:auto;margin:8px 0}
.chip{display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:5px;vertical-align:baseline}
.verdict{border-radius:6px;padding:10px 16px;margin:8px 0}
.verdict .breakdown{margin:10px 0 2px;font-weight:bold}.verdict table{background:#fff}
.verdict.ok{background:#e8f5ee;border:2px solid #009E73}.verdict.attention{background:#fdf0e6;
border:2px solid #D55E00}
.badge{display:inline-block;font-weight:bold;font-size:20px;padding:2px 12px;border-radius:4px;color:#fff}
.badge.ok{background:#009E73}.badge.attention{background:#D55E00}
.why{margin:6px 0 0;padding-left:22px}.why li{margin:4px 0}.why .measure{color:#444}
.why .where a{color:#1f5a96}.advice{font-style:italic;color:#555}
.facts{display:flex;flex-wrap:wrap;gap:10px;margin:10px 0}
.fact{border:1px solid #ddd;border-radius:6px;padding:6px 14px;min-width:120px}
.fact dt{font-size:12px;color:#666}.fact dd{margin:0;font-size:20px;font-weight:bold}
.bad{color:#CC3311;font-weight:bold}.good{color:#00734f;font-weight:bold}.muted{color:#777;font-size:12px}
.na{color:#888;font-style:italic}
.sheet{display:flex;flex-wrap:wrap;gap:8px}
.tile{margin:0;border:3px solid #ccc;border-radius:4px;padding:3px;background:#fafafa;max-width:100%}
.tile .imgs{display:flex;flex-wrap:wrap;gap:4px;align-items:flex-start}
.tile img{display:block;height:auto;image-rendering:pixelated;background:#000;max-width:100%}
.tile img.thumb{width:240px}.tile img.crop{width:96px}.tile img.depth{width:96px}
.tile figcaption{font-size:10.5px;line-height:1.35;overflow-wrap:anywhere;max-width:340px}
.tile .note{color:#8a4b00}
figure{margin:10px 0}figcaption{font-size:12px;color:#555}
.problems li{margin:2px 0}
details{margin:4px 0}summary{cursor:pointer}
@media (max-width:760px){body{padding:0 8px 32px}th,td{padding:2px 4px}table{font-size:11.5px}
.tile img.thumb{width:200px}}
@media print{nav{display:none}section{break-inside:avoid-page}}
"""

# Records how many images decoded; the page reads the same without it. Allowed by its hash in the CSP.
SCRIPT = (
    'window.addEventListener("load",function(){var n=0,a=document.images;'
    "for(var i=0;i<a.length;i++){if(a[i].complete&&a[i].naturalWidth>0){n++;}}"
    'document.body.setAttribute("data-images-total",String(a.length));'
    'document.body.setAttribute("data-images-loaded",String(n));});'
)


def _colour_css() -> str:
    """Status and split colours as classes (the CSP allows no inline style attributes)."""
    rules = [
        f".st-{s}{{background:{c}}}.tile.st-{s}{{border-color:{c};background:#fafafa}}"
        for s, c in STATUS_COLOURS.items()
    ]
    rules.append(
        f".st-unknown{{background:{UNKNOWN_STATUS_COLOUR}}}.tile.st-unknown{{border-color:{UNKNOWN_STATUS_COLOUR}}}"
    )
    rules += [f".sp-{s}{{background:{c}}}" for s, c in SPLIT_COLOURS.items()]
    rules.append(f".sp-none{{background:{NO_SPLIT_COLOUR}}}")
    return "\n".join(rules)


CSS = _CSS_BASE + _colour_css() + "\n"


def _sha256(text: str) -> str:
    return "sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii")


CSP = (
    f"default-src 'none'; img-src data:; style-src '{_sha256(CSS)}'; script-src '{_sha256(SCRIPT)}'; "
    "base-uri 'none'; form-action 'none'"
)


def _wbr(text: str) -> markupsafe.Markup:
    """Escaped text with line-break opportunities after "_" and "/" (table headers such as rmse_above_gate
    wrap there instead of mid-word)."""
    escaped = str(markupsafe.escape(text))
    return markupsafe.Markup(escaped.replace("_", "_<wbr>").replace("/", "/<wbr>"))


# A number as the report prints it: sign, digits, decimals, an exponent, a unit "%" (not inside a word, an
# HTML entity such as &#39; or a code like T01).
_NUMBER = re.compile(r"(?<![\w.&#])[-+\u2212]?\d[\d.,]*(?:e[-+]?\d+)?(?: ?%)?")


def _nums(text: str) -> markupsafe.Markup:
    """Escaped text with every number in a ``<span class="num">`` that does not wrap, so a narrow column breaks
    a cell between numbers ("6.41e-05 / 1.2e-04") but never inside one ("6.41e-" / "05")."""
    escaped = str(markupsafe.escape(text))
    return markupsafe.Markup(_NUMBER.sub(lambda m: f'<span class="num">{m.group(0)}</span>', escaped))


class _TemplateCache(jinja2.FileSystemBytecodeCache):
    """The templates compiled once and kept between runs, like ``__pycache__``: parsing and compiling them costs
    about 0.1 s in every process, loading the cached code about 1 ms. Keyed by the template's path and checked
    against its source's checksum; a cache that cannot be read or written only means compiling again."""

    def load_bytecode(self, bucket: jinja2.bccache.Bucket) -> None:
        try:
            super().load_bytecode(bucket)
        except Exception:  # a damaged or foreign cache file: compile instead
            bucket.reset()

    def dump_bytecode(self, bucket: jinja2.bccache.Bucket) -> None:
        with contextlib.suppress(OSError):  # read-only or full: the next run compiles again
            super().dump_bytecode(bucket)


def _template_cache() -> jinja2.BytecodeCache | None:
    """$XDG_CACHE_HOME/armpipe/templates (~/.cache/...), private to the user; None where it cannot be made."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    directory = Path(base) / "armpipe" / "templates"
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = directory.stat()
        if not os.access(directory, os.W_OK | os.X_OK):
            return None
        if hasattr(os, "getuid") and (info.st_uid != os.getuid() or info.st_mode & 0o022):
            return None  # someone else could plant code there: compile every time instead
    except OSError:
        return None
    return _TemplateCache(str(directory))


@cache
def _environment() -> jinja2.Environment:
    """Templates shipped inside the package (pipeline/templates), found through importlib.resources."""
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("pipeline", "templates"),
        bytecode_cache=_template_cache(),
        autoescape=jinja2.select_autoescape(default=True, default_for_string=True),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["wbr"] = _wbr
    env.filters["nums"] = _nums
    return env


# ----------------------------------------------------------------------------------------------------------
# verdict and problems


def _problems(ctx: Context, found_here: Sequence[Reason]) -> tuple[Section, int]:
    """The Problems section and the number of problems listed; ``found_here``: what the report's checks found
    (pipeline.report.checks)."""
    failed, per_recording = [], []
    for name in ctx.recordings:
        entry = ctx.summary_recording(name)
        if entry.ok is False:
            failed.append((name, f"failed: {entry.error or 'no error given'}"))
        for problem in entry.problems or ():
            per_recording.append((name, str(problem)))
    dataset = [("", str(p_)) for p_ in (ctx.summary.problems or ())]
    found = [("", r.message + (f" ({r.figure})" if r.figure else "")) for r in found_here]
    groups = [
        ("Failed recordings", failed),
        ("Per recording", per_recording),
        ("Dataset", dataset),
        ("Found by this report", found),
    ]
    total = sum(len(items) for _, items in groups)
    section = sections.section("problems", [])
    section.blocks = [Block("problems", items=tuple((t, tuple(i)) for t, i in groups if i))]
    return section, total


def _verdict(ctx: Context, reasons: Sequence[Reason], problem_count: int) -> Section:
    """The verdict renders :func:`pipeline.report.checks.qa_reasons`' reasons."""
    frames = len(ctx.samples)
    accepted = int(np.count_nonzero(ctx.status == "accepted"))
    failed = [n for n in ctx.recordings if ctx.summary_recording(n).ok is False]
    ok = not reasons
    summary_line = (
        f"{plural(len(ctx.recordings), 'recording')} read, {pct(accepted, frames)} of frames accepted, every "
        "QA threshold met."
        if ok
        else ""
    )
    version = ctx.summary.armpipe_version
    recorded = ctx.summary.params
    gate = recorded.get("gate") if isinstance(recorded, Mapping) else None
    facts = [
        ("recordings", str(len(ctx.recordings)), "total-recordings"),
        ("frames", str(frames), "total-frames"),
        ("accepted", f"{accepted} ({pct(accepted, frames)})", "total-accepted"),
        ("failed recordings", str(len(failed)), "total-failed"),
        ("problems", str(problem_count), "total-problems"),
        ("verdict reasons", str(len(reasons)), "total-reasons"),
    ]
    params = (
        f"gate allow_rmse {fmt(ctx.gate_mm, '.3g')} mm, x_range {fmt(num(ctx.summary.param('gate', 'x_range')), 'g')} m"
        if gate is not None
        else f"gate parameters {NOT_AVAILABLE}"
    )
    section = sections.section("verdict", [])
    breakdown = _status_breakdown(ctx)
    section.blocks = [
        Block("verdict", text=summary_line, items=tuple(reasons), css="ok" if ok else "attention", table=breakdown),
        Block("facts", items=tuple(facts)),
        Block("p", text=f"armpipe {version or NOT_AVAILABLE} · {params}", css="muted"),
    ]
    return section


def _status_breakdown(ctx: Context) -> Table | None:
    """Frames per status (every status, in precedence order, then unknown ones) with their share and, where
    samples have status_detail, its kinds: the verdict box's breakdown."""
    frames = len(ctx.samples)
    if not frames:
        return None
    totals = ctx.counts.by_status()
    detail = ctx.samples["status_detail"] if "status_detail" in ctx.samples.columns else None
    kinds: dict[str, list[tuple[str, int]]] = {}
    if detail is not None:
        known = notnull(detail)
        kinds_of = [str(d) for d in np.asarray(detail, dtype=object)[known].tolist()]
        pairs = Counter(zip(ctx.status[known].tolist(), kinds_of, strict=True))
        for (status, kind), n in pairs.items():
            kinds.setdefault(str(status), []).append((str(kind), int(n)))
    rows = []
    for status in ctx.statuses:
        n = int(totals.get(status, 0))
        parts = sorted(kinds.get(status, []), key=lambda kv: (-kv[1], kv[0]))
        rows.append(
            Row(
                [
                    Cell(status, chip=status_class(status)),
                    Cell(str(n), numeric=True, attrs={"data-count": str(n)}),
                    Cell(pct(n, frames), numeric=True),
                    Cell(" · ".join(f"{k} {c}" for k, c in parts) if parts else ("—" if n else "")),
                ],
                attrs={"data-status": status},
            )
        )
    headers = [Cell("status"), Cell("frames"), Cell("share"), Cell("kinds (status_detail)")]
    return Table(headers, rows, "verdict-statuses")


# ----------------------------------------------------------------------------------------------------------
# the page


def build_report(
    samples: Any,
    summary: BatchSummary | Mapping[str, Any] | None,
    evidence: Mapping[tuple[str, int], Any] | None = None,
    metrics: Mapping[str, Any] | None = None,
    model_figures: Sequence[Path] = (),
    *,
    qa: QaParams | None = None,
    calibration: Mapping[str, Any] | None = None,
    verdict: list | None = None,
    dwells: Any = None,
) -> str:
    """The QA report as one self-contained HTML string.

    ``evidence`` maps (recording, frame_index) to a :class:`pipeline.records.FrameEvidence` or a bare RGB crop;
    ``calibration`` is calibration.json's content (its section is left out without it); ``verdict`` (a list)
    receives the verdict's reasons (none: every QA threshold met), for the console; ``dwells``: dwells.parquet's
    rows (pipeline.split.dwells; its section says "not available" without them).
    """
    ctx = build_context(samples, summary, qa or QaParams())
    # the checks first, from the records alone: nothing a section renders below decides a reason
    summary_or_none = ctx.summary if ctx.has_summary else None
    stats = sample_stats(ctx)
    reasons = qa_reasons(summary_or_none, stats, ctx.qa)  # the verdict, decided there alone
    found_here = consistency_reasons(summary_or_none, stats, ctx.qa) + joint_gap_notes(summary_or_none, ctx.recordings)
    trajectories = sections.trajectory_frame(ctx)
    body = [
        sections.inventory(ctx),
        sections.status_counts(ctx),
        sections.timeline(ctx, trajectories),
        sections.trajectories_section(ctx, trajectories),
        sections.dwells_section(ctx, dwells),
        sections.rmse_section(ctx),
        sections.residuals(ctx),
        sections.workspace(ctx),
        sections.joints(ctx),
        sections.sync(ctx),
        sections.detection(ctx),
        sections.online(ctx),
        contact.contact_sheet(ctx, evidence),
    ]
    if isinstance(calibration, Mapping) and calibration:
        body.append(model.calibration(ctx, calibration))
    body.append(model.model(ctx, metrics, model_figures))
    problems, problem_count = _problems(ctx, found_here)
    if verdict is not None:
        verdict.extend(reasons)
    page = [_verdict(ctx, reasons, problem_count), *body, problems]
    for number, sec in enumerate(page, start=1):
        sec.number = number
    template = _environment().get_template("report.html.j2")
    return template.render(
        sections=page,
        titles=sections.TITLES,
        css=CSS,
        script=SCRIPT,
        csp=CSP,
        figures=ctx.figures,
    )


def write_report(
    path: Path,
    samples: Any,
    summary: BatchSummary | Mapping[str, Any] | None,
    evidence: Mapping[tuple[str, int], Any] | None = None,
    metrics: Mapping[str, Any] | None = None,
    model_figures: Sequence[Path] = (),
    *,
    qa: QaParams | None = None,
    calibration: Mapping[str, Any] | None = None,
    verdict: list | None = None,
    dwells: Any = None,
) -> Path:
    """Build the report and write it atomically to ``path`` (qa/report.html)."""
    html = build_report(
        samples, summary, evidence, metrics, model_figures, qa=qa, calibration=calibration, verdict=verdict,
        dwells=dwells,
    )  # fmt: skip
    return write_text_atomic(path, html)


__all__ = ["CSP", "CSS", "SCRIPT", "build_report", "write_report"]
