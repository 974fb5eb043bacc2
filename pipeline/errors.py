"""One exception root for everything a user can cause; the CLI turns these into one-line messages."""

from __future__ import annotations

from pathlib import Path


class PipelineError(Exception):
    """Root of armpipe's errors. ``str(err)`` is the one-line message shown to users.

    The message names the file, then the topic (when there is one), then the problem.
    """

    exit_code = 2  # what the command line exits with

    def __init__(self, problem: str, *, path: str | Path | None = None, topic: str | None = None) -> None:
        self.problem = problem
        self.path = str(path) if path is not None else None
        self.topic = topic
        super().__init__(self._render())

    def _render(self) -> str:
        parts = []
        if self.path:
            parts.append(self.path)
        if self.topic:
            parts.append(f"topic {self.topic}")
        parts.append(self.problem)
        return ": ".join(parts)


class OutputError(PipelineError):
    """The outputs could not be written (disk full, permissions): exit 1, the previous outputs unchanged."""

    exit_code = 1


class ConfigError(PipelineError):
    """A params or robot file is missing, malformed or inconsistent."""


class RecordingError(PipelineError):
    """A recording cannot be opened or read at all (not a recording, empty, unknown layout)."""


class DecodeError(PipelineError):
    """A message on a configured topic cannot be decoded (unknown type, size vs step, bad encoding)."""


class DataError(PipelineError):
    """Decoded data is unusable (NaN joints, missing joint names, no frames)."""


class DamageError(PipelineError):
    """Bytes of a recording that are not what its format says (a length past its record, a checksum, a count
    that does not fit). Raised by the readers' own checks and caught by them, which report what it cost and
    read on: only library calls on the file's bytes are caught more broadly, so that a bug in armpipe is never
    reported as a damaged recording."""
