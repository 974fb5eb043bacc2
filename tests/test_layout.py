"""The package reads as the pipeline: imports go one way, from a later layer to an earlier one, never back.

Each unit is a subpackage of ``pipeline`` or one of its top-level modules. A unit may import itself and any
unit of an earlier layer; an import of a later layer's unit (at module level or inside a function) is a
layering error, and so is any cycle between units.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"

# Earliest first. Units in one tuple are one layer (they may import each other).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "textsafe", "stats", "resources"),
    ("logs", "yamlfile"),
    ("geometry",),
    ("records",),
    ("params",),
    ("io",),
    ("readers",),
    ("sync",),
    ("vision",),
    ("ingest",),
    ("gate",),
    ("split",),
    ("calibration",),
    ("learning",),
    ("report",),
    ("exporters",),
    ("simulate",),
    ("stages",),
    ("run",),
    ("commands",),
    ("cli", "__init__"),
    ("__main__",),  # python -m pipeline: the command line, above everything
)
LAYER_OF = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def _unit(dotted: str) -> str | None:
    parts = dotted.split(".")
    if parts[0] != "pipeline":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {name for name in found if name == "pipeline" or name.startswith("pipeline.")}


def _unit_edges() -> dict[tuple[str, str], list[str]]:
    modules = _modules()
    edges: dict[tuple[str, str], list[str]] = {}
    for module, path in modules.items():
        src = _unit(module)
        for name in _imports(path):
            while name not in modules and "." in name:  # ``from pkg import name`` names a member, not a module
                name = name.rsplit(".", 1)[0]
            dst = _unit(name)
            if dst is None or dst == src or (name == "pipeline" and module.startswith("pipeline.")):
                continue
            edges.setdefault((src, dst), []).append(module)
    return edges


def test_every_unit_has_a_layer():
    units = {_unit(m) for m in _modules()}
    assert units - set(LAYER_OF) == set(), "a new package or top-level module needs a place in LAYERS"
    assert set(LAYER_OF) - units == set(), "LAYERS names a unit that is gone"


def test_imports_go_from_later_layers_to_earlier_ones():
    backwards = sorted(
        f"{'/'.join(sorted(set(who)))} ({src}) imports {dst}"
        for (src, dst), who in _unit_edges().items()
        if LAYER_OF[dst] > LAYER_OF[src] or (LAYER_OF[dst] == LAYER_OF[src] and (dst, src) in _unit_edges())
    )
    assert backwards == []


def test_at_most_a_dozen_modules_at_the_top():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= 12, top


def test_the_layering_check_catches_a_backward_import(tmp_path, monkeypatch):
    """The check itself can fail: a geometry module importing the report is reported."""
    fake = tmp_path / "pipeline"
    (fake / "geometry").mkdir(parents=True)
    (fake / "report").mkdir()
    (fake / "geometry" / "__init__.py").write_text("")
    (fake / "geometry" / "bad.py").write_text("from pipeline.report.page import x\n")
    (fake / "report" / "__init__.py").write_text("")
    (fake / "report" / "page.py").write_text("x = 1\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    edges = _unit_edges()
    assert ("geometry", "report") in edges
    assert LAYER_OF["report"] > LAYER_OF["geometry"]
