"""Build hook: a wheel carries armpipe's data files inside the package.

The repository's top-level ``schemas/``, ``robots/`` and ``params.yaml`` stay the one source of truth (README,
dvc.yaml and the tests name them there); building copies them into ``pipeline/_resources/`` of the build tree, where
``pipeline.resources`` finds them through importlib.resources. Everything else is in pyproject.toml.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
RESOURCES = {"schemas": "*.yaml", "robots": "*.yaml"}  # folder -> files copied
FILES = ("params.yaml",)
TARGET = Path("pipeline") / "_resources"


def resource_files() -> list[tuple[Path, Path]]:
    """(source, path below pipeline/_resources) for every shipped data file."""
    out = [(ROOT / name, Path(name)) for name in FILES]
    for folder, pattern in RESOURCES.items():
        out += [(p, Path(folder) / p.name) for p in sorted((ROOT / folder).glob(pattern))]
    missing = [str(src) for src, _ in out if not src.is_file()]
    if missing or len(out) == len(FILES):
        raise SystemExit(f"armpipe build: data files missing: {missing or list(RESOURCES)}")
    return out


class BuildPyWithResources(build_py):
    """build_py, then the data files into build_lib/pipeline/_resources/ (not in editable mode: there the
    checkout's own files are read)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib) / TARGET
        for src, rel in resource_files():
            dest = target / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if getattr(self, "editable_mode", False):
            return outputs
        return outputs + [str(Path(self.build_lib) / TARGET / rel) for _, rel in resource_files()]


setup(cmdclass={"build_py": BuildPyWithResources})
