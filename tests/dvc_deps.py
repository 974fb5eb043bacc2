"""Each DVC stage's code dependencies, computed from the imports of its entry point.

Run ``python tests/dvc_deps.py`` to print, per stage, the pipeline files dvc.yaml must list; a test fails when
dvc.yaml lacks one. The closure starts at the stage's entry function: the imports at its module's top, the
imports inside that function and inside every function of the same module it calls (by name), then every
import, at any depth, of each pipeline module reached. ``pipeline/cli.py`` (the dispatcher of every stage)
and ``pipeline/__init__.py`` are left out.
"""

from __future__ import annotations

import ast
import sys
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "pipeline"
SKIPPED = {"pipeline/cli.py", "pipeline/__init__.py"}

# stage -> (module, entry function)
ENTRY_POINTS: dict[str, tuple[str, str]] = {
    "ingest": ("pipeline.commands.ingest", "dvc_ingest"),
    "sync": ("pipeline.commands.sync", "dvc_sync"),
    "locate": ("pipeline.commands.locate", "dvc_locate"),
    "calibrate": ("pipeline.commands.calibrate", "dvc_calibrate"),
    "gate": ("pipeline.commands.gate", "dvc_gate"),
    "split": ("pipeline.commands.split", "dvc_split"),
    "train": ("pipeline.learning.train", "train_models"),
    "evaluate": ("pipeline.learning.evaluate", "evaluate_models"),
    "report": ("pipeline.commands.report", "dvc_report"),
}


def module_file(module: str) -> Path | None:
    base = ROOT / Path(*module.split("."))
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _imported_modules(node: ast.AST, current: str) -> set[str]:
    """pipeline modules named by the import statements under ``node`` (``from pkg import name`` counts
    ``pkg.name`` when that is a module)."""
    out: set[str] = set()
    package = (
        current if module_file(current) and module_file(current).name == "__init__.py" else current.rsplit(".", 1)[0]
    )
    for sub in ast.walk(node):
        if isinstance(sub, ast.Import):
            names = [a.name for a in sub.names]
        elif isinstance(sub, ast.ImportFrom):
            base = sub.module or ""
            if sub.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - sub.level + 1] + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in sub.names]
        else:
            continue
        for name in names:
            if name == PACKAGE or name.startswith(PACKAGE + "."):
                parts = name.split(".")
                for i in range(2, len(parts) + 1):  # parent packages' __init__ run too
                    if module_file(".".join(parts[:i])) is not None:
                        out.add(".".join(parts[:i]))
    return out


@cache
def _tree(module: str) -> ast.Module:
    path = module_file(module)
    assert path is not None, module
    return ast.parse(path.read_text(encoding="utf-8"))


def _module_closure(start: set[str]) -> set[str]:
    seen: set[str] = set()
    todo = list(start)
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        todo.extend(_imported_modules(_tree(mod), mod) - seen)
    return seen


def _entry_imports(module: str, function: str) -> set[str]:
    tree = _tree(module)
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)}
    top = ast.Module(body=[n for n in tree.body if not isinstance(n, ast.FunctionDef | ast.ClassDef)], type_ignores=[])
    found = _imported_modules(top, module)
    todo, done = [function], set()
    while todo:
        name = todo.pop()
        if name in done or name not in functions:
            continue
        done.add(name)
        node = functions[name]
        found |= _imported_modules(node, module)
        todo.extend(n.id for n in ast.walk(node) if isinstance(n, ast.Name) and n.id in functions)
    return found - {module}


def stage_code_deps(stage: str) -> list[str]:
    """The pipeline files stage ``stage`` runs, relative to the repository root."""
    module, function = ENTRY_POINTS[stage]
    modules = _module_closure(_entry_imports(module, function)) | {module}
    files = {str(module_file(m).relative_to(ROOT)) for m in modules}
    return sorted(files - SKIPPED)


if __name__ == "__main__":
    for name in sys.argv[1:] or ENTRY_POINTS:
        print(f"{name}:")
        for dep in stage_code_deps(name):
            print(f"  - {dep}")
