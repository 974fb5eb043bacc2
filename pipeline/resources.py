"""Files armpipe ships: table schemas, the bundled robot descriptions and the default params.yaml.

The repository's top-level ``schemas/``, ``robots/`` and ``params.yaml`` are the one source of truth (README,
dvc.yaml and the tests name them there). A built wheel carries copies of them in ``pipeline/_resources/`` (setup.py
copies them at build time), so an installed armpipe needs no repository. In a source checkout or an editable
install there is no ``_resources/``, and the top-level files themselves are read.

Everything here goes through :mod:`importlib.resources`, never through the working directory.
"""

from __future__ import annotations

import logging
from functools import cache
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

log = logging.getLogger(__name__)

PACKAGED = "_resources"  # inside the pipeline package of a built wheel
SCHEMAS = "schemas"
ROBOTS = "robots"


@cache
def resource_root() -> Traversable:
    """The folder holding ``schemas/``, ``robots/`` and ``params.yaml``: the package's copy when installed from a
    wheel, else the source checkout's top level."""
    packaged = files("pipeline").joinpath(PACKAGED)
    if packaged.is_dir():
        return packaged
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / SCHEMAS).is_dir():
        return checkout
    raise FileNotFoundError(
        f"armpipe's data files are missing: neither {packaged} nor {checkout / SCHEMAS} exists "
        "(a wheel built without setup.py's resource copy?)"
    )


def schema_names() -> list[str]:
    return sorted(p.name[: -len(".yaml")] for p in resource_root().joinpath(SCHEMAS).iterdir() if _is_yaml(p))


def has_schema(name: str) -> bool:
    return resource_root().joinpath(SCHEMAS, f"{name}.yaml").is_file()


def schema_text(name: str) -> str:
    """The text of ``schemas/<name>.yaml``."""
    entry = resource_root().joinpath(SCHEMAS, f"{name}.yaml")
    if not entry.is_file():
        raise FileNotFoundError(f"no table schema {name!r} (known: {', '.join(schema_names())})")
    return entry.read_text(encoding="utf-8")


def bundled_robot_names() -> list[str]:
    """Stems of the bundled robot files (``hex7bot_left``, ``hex7bot_right``)."""
    return sorted(p.name[: -len(".yaml")] for p in resource_root().joinpath(ROBOTS).iterdir() if _is_yaml(p))


def bundled_robot_path(name: str) -> Path:
    """A real file path of the bundled robot ``name`` (a stem such as ``hex7bot_left``, or ``hex7bot_left.yaml``).

    Wheels are installed unpacked, so the resource is a file on disk; its path is what Robot.source and
    summary.json record.
    """
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    entry = resource_root().joinpath(ROBOTS, f"{stem}.yaml")
    if not entry.is_file():
        raise FileNotFoundError(f"no bundled robot {stem!r} (bundled: {', '.join(bundled_robot_names())})")
    return Path(str(entry))


def bundled_robot_for(path: str | Path) -> Path | None:
    """The bundled robot that ``path`` names, when ``path`` ends in ``robots/<bundled name>.yaml``; else None.

    params.yaml says ``robot: robots/hex7bot_left.yaml`` relative to the params file (or, without a params file,
    to nothing at all); outside the repository that file is not there, and the bundled copy is meant.
    """
    p = Path(path)
    if p.parent.name != ROBOTS or p.suffix != ".yaml" or p.stem not in bundled_robot_names():
        return None
    return bundled_robot_path(p.stem)


def resolve_robot_path(value: str | Path, base_dir: str | Path) -> Path:
    """Where the robot file of a params ``robot:`` value is: absolute as given; relative to ``base_dir`` when it
    exists there; else the bundled robot it names (``robots/hex7bot_left.yaml`` -> the packaged copy); else
    ``base_dir / value`` (which then fails to load with a message naming it)."""
    p = Path(value)
    if p.is_absolute():
        return p
    local = Path(base_dir) / p
    if local.exists():
        return local
    bundled = bundled_robot_for(p)
    return bundled if bundled is not None else local


def _is_yaml(entry: Traversable) -> bool:
    return entry.is_file() and entry.name.endswith(".yaml") and not entry.name.startswith(".")
