"""Shared fixtures. Keep this small: helpers live in their own modules (recording_writers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from recording_writers import FORMATS, Event, recording_path, sample_stream, write_recording

SHARED_DIR = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """../shared beside the project (read-only); tests that need it skip when it is absent."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"{SHARED_DIR} is absent")
    return SHARED_DIR


@pytest.fixture(scope="session")
def rosbag2_fixtures(shared_dir: Path) -> list[Path]:
    """The real rosbag2 recordings (written by ROS 2's own recorder) in ../shared/fixtures/rosbag2."""
    folders = sorted(p for p in (shared_dir / "fixtures" / "rosbag2").iterdir() if (p / "metadata.yaml").is_file())
    if not folders:
        pytest.skip("no rosbag2 fixtures in ../shared")
    return folders


@pytest.fixture(scope="session")
def sample_events() -> list[Event]:
    """One small deterministic session (1 s) in log-time order."""
    return sample_stream()


@pytest.fixture(scope="session")
def sample_recordings(tmp_path_factory: pytest.TempPathFactory, sample_events: list[Event]) -> dict[str, Path]:
    """``sample_events`` written once in every format: format -> path (written once per test session)."""
    folder = tmp_path_factory.mktemp("recordings")
    return {fmt: write_recording(sample_events, recording_path(folder, fmt), fmt) for fmt in FORMATS}
