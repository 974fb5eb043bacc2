"""The run's summary table: recording-derived strings never act as markup or escapes."""

from __future__ import annotations

import io

from rich.console import Console

from pipeline.io.summary import BatchSummary, as_summary
from pipeline.io.tables import STATUSES
from pipeline.textsafe import safe_text


def _summary(name: str, problem: str, error: str) -> BatchSummary:
    counts = dict.fromkeys(STATUSES, 1)
    return as_summary(
        {
            "recordings": {
                name: {"ok": True, "frames": 6, "counts": counts, "problems": [problem]},
                f"{name}-2": {"ok": False, "error": error},
            },
            "totals": {"frames": 6, "counts": counts, "failed": 1},
        }
    )


def test_names_and_problems_with_markup_and_escapes_print_inert():
    from pipeline.run.terminal import summary_table

    name = "rec[/]\x1b[31m"
    problem = "joint [bold]j[/] on topic /x\x1b]0;pwned\x07"
    error = "bad[/]: \x1b[2J cleared"
    buf = io.StringIO()
    Console(file=buf, width=300).print(summary_table(_summary(name, problem, error)))  # MarkupError before
    out = buf.getvalue()
    assert "\x1b" not in out and "\x07" not in out
    for text in (name, problem, f"FAILED: {error}"):
        assert safe_text(text) in out  # every character still shown, as written
