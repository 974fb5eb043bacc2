"""``armpipe`` as a separate process (the installed console script of this venv), for tests of the command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ARMPIPE = Path(sys.executable).with_name("armpipe")


def run_armpipe(*args: object, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``armpipe ARGS`` in ``cwd``; stdout and stderr captured as text."""
    return subprocess.run([str(ARMPIPE), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=timeout)
