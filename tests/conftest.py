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


@pytest.fixture(scope="session")
def small_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s simulated session (320x240, with its truth beside it) shared by the stage tests."""
    from pipeline.simulate import SimConfig, simulate_session

    out = tmp_path_factory.mktemp("stage_session") / "small_session.mcap"
    simulate_session(out, SimConfig(duration_s=3.0, seed=21, width=320, height=240))
    return out


@pytest.fixture(scope="session")
def repo_params():
    """The project's params.yaml, loaded."""
    from pipeline.params import load_params

    return load_params(Path(__file__).resolve().parents[1] / "params.yaml")


@pytest.fixture(scope="session")
def no_tf_static(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s session recorded without /tf_static."""
    from pipeline.simulate import SimConfig, simulate_session

    out = tmp_path_factory.mktemp("stages") / "no_tf.mcap"
    simulate_session(out, SimConfig(duration_s=3.0, seed=5, width=320, height=240, write_tf_static=False))
    return out


@pytest.fixture(scope="session")
def miscalibrated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Camera stamps 30 ms after sense time and a /tf_static 4 mm and 0.5 degree off the true pose."""
    from pipeline.simulate import SimConfig, simulate_session

    out = tmp_path_factory.mktemp("stages") / "miscalibrated.mcap"
    config = SimConfig(
        duration_s=12.0,
        seed=11,
        width=320,
        height=240,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
    )
    simulate_session(out, config)
    return out
