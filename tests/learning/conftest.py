"""Fixtures the learning tests share."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.geometry.robot import Robot, load_robot

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def robot() -> Robot:
    """The project's nominal left arm."""
    return load_robot(ROOT / "robots" / "hex7bot_left.yaml")
