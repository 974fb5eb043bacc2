"""Logging for armpipe: configured once, by the CLI, to stderr in one format.

Library code only ever does ``log = logging.getLogger(__name__)`` and logs; it never configures logging. The CLI
calls :func:`configure` once with the verbosity of ``-v`` / ``-q``:

- quiet (``-q``): errors only, from armpipe and from the libraries it uses; no progress bars, no summary table;
- normal: armpipe's warnings and errors (progress bars and the summary table are not logging);
- verbose (``-v``): armpipe's debug log too (training epochs, per-stage timings); other libraries stay at warning,
  since their debug output (matplotlib's font search, fsspec, ...) would bury armpipe's.

The verbosity is also put in the environment (``ARMPIPE_LOG``) so that worker processes started with ``spawn`` can
call :func:`configure_from_env` and log at the same level.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

Verbosity = Literal["quiet", "normal", "verbose"]
FORMAT = "armpipe %(levelname)s %(name)s: %(message)s"
ENV = "ARMPIPE_LOG"
_LEVELS: dict[str, tuple[int, int]] = {  # verbosity -> (armpipe's level, other libraries' level)
    "quiet": (logging.ERROR, logging.ERROR),
    "normal": (logging.WARNING, logging.WARNING),
    "verbose": (logging.DEBUG, logging.WARNING),
}
_handler: logging.Handler | None = None
_verbosity: Verbosity = "normal"
log = logging.getLogger("pipeline")


def configure(verbosity: Verbosity = "normal") -> None:
    """Install the one stderr handler (once; a second call only changes the levels)."""
    global _handler, _verbosity
    if verbosity not in _LEVELS:
        raise ValueError(f"unknown verbosity {verbosity!r}")
    ours, others = _LEVELS[verbosity]
    root = logging.getLogger()
    if _handler is None:
        _handler = logging.StreamHandler(sys.stderr)
        _handler.setFormatter(logging.Formatter(FORMAT))
        root.addHandler(_handler)
    root.setLevel(others)
    logging.getLogger("pipeline").setLevel(ours)
    logging.captureWarnings(True)
    _verbosity = verbosity
    os.environ[ENV] = verbosity


def configure_from_env() -> None:
    """For worker processes: the verbosity the CLI chose (normal when none was set)."""
    value = os.environ.get(ENV, "normal")
    configure(value if value in _LEVELS else "normal")  # type: ignore[arg-type]


def verbosity() -> Verbosity:
    return _verbosity


def is_quiet() -> bool:
    """True under ``-q``: only errors reach the terminal (no progress, no summary table)."""
    return _verbosity == "quiet"


@contextmanager
def timed(what: str, logger: logging.Logger | None = None) -> Iterator[None]:
    """Log ``what`` and its wall time at debug level when the block ends (``-v`` shows it as
    ``what: N.NN s``, the line bench/bench_command.py reads each stage's time from)."""
    start = time.perf_counter()
    try:
        yield
    finally:
        (logger or log).debug("%s: %.2f s", what, time.perf_counter() - start)
