"""``armpipe dvc-stages``: the recordings folder as DVC sees it, one stage instance per recording.

dvc.yaml's per-recording stages (ingest, sync, locate) are ``foreach`` stages over the ``archive`` mapping of
``archive.yaml`` (DVC's ``vars``), which this command writes from params' ``recordings`` folder:

```yaml
archive:
  lab_session_demo: {name: lab_session_demo, path: recordings/lab_session_demo.mcap}
```

DVC names the instances ``ingest@lab_session_demo`` and so on, each with its own recording as its dependency and
its own folder as its output: after a recording is added (and this command run), ``dvc repro`` runs that
recording's three stages and the batch-level ones, nothing else. A recording that is gone loses its stages; its
folders under data/ are removed here, so the batch-level stages (which read every folder there) drop it too.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import ConfigError
from pipeline.io.atomic import write_text_atomic
from pipeline.params import Params

log = logging.getLogger(__name__)

ARCHIVE_FILE = Path("archive.yaml")
PER_RECORDING_DIRS = ("data/ingest", "data/sync", "data/locate")
_UNSAFE = re.compile(r"[^A-Za-z0-9_-]")  # DVC stage names allow letters, digits, _ and - only
HEADER = (
    "# Written by `armpipe dvc-stages` from params.yaml's `recordings` folder: one DVC stage instance per\n"
    "# recording (dvc.yaml's foreach over `archive`). Run it again after adding or removing recordings.\n"
)


def stage_key(name: str) -> str:
    """The recording's DVC stage key: its name, or (when that has characters DVC refuses) a safe form of it
    with a short hash of the name, so two names never share a key."""
    if not _UNSAFE.search(name):
        return name
    return _UNSAFE.sub("_", name) + "-" + hashlib.sha256(name.encode("utf-8")).hexdigest()[:8]


def archive_entries(params: Params) -> dict[str, dict[str, str]]:
    """``{stage key: {name, path}}`` for every recording under params' ``recordings`` (paths relative to here)."""
    from pipeline.readers import check_unique_names, find_recordings, recording_name

    paths = []
    for p in find_recordings([params.recordings_path]):
        if p.is_file() or p.is_dir():
            paths.append(p)
        else:  # DVC refuses a missing dependency (and would block hashing a FIFO): said, not listed
            what = "a symbolic link whose target does not exist" if not p.exists() else "not a regular file"
            log.warning("%s: %s: left out of %s", p, what, ARCHIVE_FILE)
    check_unique_names(paths)
    out: dict[str, dict[str, str]] = {}
    for p in paths:
        rel = os.path.relpath(p)
        if any(c in rel for c in "'\n\r"):
            raise ConfigError("a recording path with a quote or a line break cannot go into dvc.yaml", path=p)
        name = recording_name(p)
        out[stage_key(name)] = {"name": name, "path": rel}
    return dict(sorted(out.items()))


def read_archive(path: Path = ARCHIVE_FILE) -> dict[str, Any]:
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    return dict(data.get("archive") or {})


def write_archive(params: Params, path: Path = ARCHIVE_FILE) -> tuple[list[str], list[str], list[str]]:
    """Write archive.yaml (only when it changes) and remove per-recording folders under data/ of recordings no
    longer listed; returns (added, removed, kept) recording names."""
    entries = archive_entries(params)
    old = {v["name"] for v in read_archive(path).values() if isinstance(v, dict) and "name" in v}
    names = {v["name"] for v in entries.values()}
    text = HEADER + yaml.safe_dump({"archive": entries}, sort_keys=True, default_flow_style=None, width=120)
    if not path.is_file() or path.read_text(encoding="utf-8") != text:
        write_text_atomic(path, text)
    for folder in PER_RECORDING_DIRS:
        d = Path(folder)
        if d.is_dir():
            for sub in sorted(
                p for p in d.iterdir() if p.is_dir() and p.name not in names and not p.name.startswith(".")
            ):
                shutil.rmtree(sub)
    return sorted(names - old), sorted(old - names), sorted(names & old)
