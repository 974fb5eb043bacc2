"""Docs and code agree: every relative link in README.md and docs/*.md resolves, every generated block is what
its generator writes today, and README's first lines are the two commands that CI and newcomers run.

``.venv/bin/python tests/test_docs.py`` rewrites the generated blocks (between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->``) from their sources.
"""

from __future__ import annotations

import re
import shlex
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # as a script: import this checkout's pipeline

from pipeline.io.tables import load_schema, markdown_status_details, markdown_statuses, markdown_table  # noqa: E402

README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_LINES = 150


def _params_yaml() -> str:
    return "```yaml\n" + (ROOT / "params.yaml").read_text(encoding="utf-8").rstrip("\n") + "\n```"


# (file, block name) -> the text between its markers
GENERATED: dict[tuple[str, str], Callable[[], str]] = {
    ("docs/outputs.md", "samples-schema"): lambda: markdown_table("samples"),
    ("docs/outputs.md", "samples-status-details"): lambda: markdown_status_details("samples"),
    ("docs/outputs.md", "dwells-schema"): lambda: markdown_table("dwells"),
    ("docs/outputs.md", "dwells-statuses"): lambda: markdown_statuses("dwells"),
    ("docs/recordings.md", "truth-schema"): lambda: markdown_table("truth"),
    ("docs/params.md", "params-yaml"): _params_yaml,
}


def _pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def _prose(text: str) -> Iterator[tuple[int, str]]:
    """The lines of a Markdown page outside fenced code blocks (numbered from 1), inline code spans blanked."""
    fence = None
    for number, line in enumerate(text.splitlines(), 1):
        marker = re.match(r"\s*(```+|~~~+)", line)
        if marker:
            if fence is None:
                fence = marker.group(1)[0] * 3
            elif marker.group(1).startswith(fence):
                fence = None
            continue
        if fence is None:
            yield number, re.sub(r"`+[^`]*`+", "``", line)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped (not - or _), spaces to hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip()).lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    fence = None
    for line in page.read_text(encoding="utf-8").splitlines():  # headings keep their code spans for the slug
        marker = re.match(r"\s*(```+|~~~+)", line)
        if marker:
            fence = None if fence else marker.group(1)[0]
            continue
        m = re.match(r"#{1,6} +(.+?) *#* *$", line)
        if fence is None and m:
            slug = _slug(m.group(1))
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _links(page: Path) -> list[tuple[int, str]]:
    found = []
    for number, line in _prose(page.read_text(encoding="utf-8")):
        for target in re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", line):
            found.append((number, target))
    return found


def _block(text: str, name: str) -> str:
    begin, end = f"<!-- {name}:begin -->\n", f"\n<!-- {name}:end -->"
    assert text.count(begin) == 1 and text.count(end) == 1, f"markers of {name!r}"
    return text.split(begin, 1)[1].split(end, 1)[0]


def write_generated() -> None:
    for (rel, name), generate in GENERATED.items():
        path = ROOT / rel
        text = path.read_text(encoding="utf-8")
        pattern = re.compile(rf"(<!-- {name}:begin -->\n).*?\n?(<!-- {name}:end -->)", re.S)
        assert len(pattern.findall(text)) == 1, f"{rel}: markers of {name!r}"
        block = generate()
        path.write_text(pattern.sub(lambda m, b=block: m.group(1) + b + "\n" + m.group(2), text), encoding="utf-8")


# --- links ----------------------------------------------------------------------------------------------


def test_every_relative_link_resolves_to_a_file_and_a_heading():
    problems = []
    count = 0
    for page in _pages():
        for line, target in _links(page):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...: not checked offline
                continue
            count += 1
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / unquote(path_part)).resolve() if path_part else page
            where = f"{page.relative_to(ROOT)}:{line}: {target}"
            if not dest.exists():
                problems.append(f"{where}: no such file")
            elif not dest.is_relative_to(ROOT):
                problems.append(f"{where}: outside the repository")
            elif anchor:
                if dest.suffix != ".md":
                    problems.append(f"{where}: an anchor into a file that is not Markdown")
                elif anchor not in _anchors(dest):
                    problems.append(f"{where}: no heading with anchor #{anchor} in {dest.relative_to(ROOT)}")
    assert not problems, "\n".join(problems)
    assert count > 40  # the checker found the links (README alone has 16)


def test_the_slug_is_githubs():
    assert _slug("Gate threshold with `gate.model: calibrated`") == "gate-threshold-with-gatemodel-calibrated"
    assert _slug("ingest -> gate") == "ingest---gate"
    assert _slug("truth.parquet columns") == "truthparquet-columns"


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t.partition("#")[0]).resolve() for _, t in _links(README) if t.partition("#")[0]}
    assert set(DOCS.glob("*.md")) - linked == set()


def test_the_readme_shows_the_report_screenshot():
    images = re.findall(r"!\[[^\]]+\]\(([^)]+)\)", README.read_text(encoding="utf-8"))
    assert "docs/report.png" in images
    assert (ROOT / "docs" / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- generated blocks -----------------------------------------------------------------------------------


def test_every_generated_block_is_current():
    stale = [
        f"{rel} ({name})"
        for (rel, name), generate in GENERATED.items()
        if _block((ROOT / rel).read_text(encoding="utf-8"), name) != generate()
    ]
    assert not stale, f"stale: {stale}; run .venv/bin/python tests/test_docs.py"


def test_no_page_has_markers_without_a_generator():
    known = {(rel, name) for rel, name in GENERATED}
    for page in _pages():
        rel = str(page.relative_to(ROOT))
        for name in re.findall(r"<!-- ([a-z0-9-]+):begin -->", page.read_text(encoding="utf-8")):
            assert (rel, name) in known, f"{rel}: block {name!r} has no generator in GENERATED"


def test_samples_schema_holds_the_contract_columns():
    names = load_schema("samples").names
    contract = [
        "recording",
        "stamp_ns",
        "status",
        *[f"joint_{i}" for i in range(1, 7)],
        "end_effector_x",
        "end_effector_y",
        "end_effector_z",
        "end_effector_roll",
        "end_effector_pitch",
        "end_effector_yaw",
        "led_u",
        "led_v",
        "depth_3D_x",
        "depth_3D_y",
        "depth_3D_z",
        "rmse",
        "trajectory_id",
        "split",
    ]
    assert [c for c in names if c in contract] == contract


# --- the README -----------------------------------------------------------------------------------------


def test_readme_starts_with_the_setup_and_run_and_the_test_commands_ci_uses():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "# armpipe"
    start = lines.index("```bash")
    assert all(not line.strip() for line in lines[1:start])  # the first thing after the title
    end = lines.index("```", start + 1)
    demo, tests = lines[start + 1 : end]  # exactly two commands

    setup, run = demo.split(" && ")
    assert shlex.split(setup) == ["bash", "scripts/setup.sh"]
    demo_args = ["run", "recordings/", "--params", "params.yaml", "--out", "out/demo"]
    assert shlex.split(run) == [".venv/bin/armpipe", *demo_args]
    assert (ROOT / "scripts" / "setup.sh").is_file() and (ROOT / "params.yaml").is_file()
    assert any((ROOT / "recordings").glob("*.mcap"))

    setup, pytest = tests.split(" && ")
    assert shlex.split(setup) == ["bash", "scripts/setup.sh", "--with-browser"]
    assert shlex.split(pytest)[:3] == [".venv/bin/python", "-m", "pytest"]
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert tests in ci  # CI runs that very line, not one that merely contains it


def test_readme_is_a_newcomers_page():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines; the reference belongs in docs/"


if __name__ == "__main__":
    write_generated()
    print("rewrote:", ", ".join(f"{rel} ({name})" for rel, name in GENERATED))
