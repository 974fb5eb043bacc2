"""Damaging a recording and reading back what survives: shared by the reader tests (tests/readers/)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from recording_writers import storage_file

from pipeline.readers import RecordingReader, open_recording


def damaged_copy(recording: Path, target: Path, damage: Any) -> Path:
    """A copy of ``recording`` whose storage file has been passed through ``damage(bytes) -> bytes``."""
    storage = storage_file(recording)
    if recording.is_dir():
        shutil.copytree(recording, target)
        damaged_file = target / storage.name
    else:
        damaged_file = target
    damaged_file.write_bytes(damage(storage.read_bytes()))
    return target


def in_order_within(got: list, expected: list) -> bool:
    """Whether ``got`` is ``expected`` with some items left out (order kept)."""
    remaining = iter(expected)
    return all(item in remaining for item in got)


def messages_per_topic(reader: RecordingReader) -> dict[str, int]:
    """How many raw messages ``reader`` yields on each topic."""
    read: dict[str, int] = {}
    for topic, _, _ in reader.raw_messages():
        read[topic] = read.get(topic, 0) + 1
    return read


def topic_counts(path: Path) -> dict[str, tuple[str, int]]:
    with open_recording(path) as reader:
        return {name: (info.msgtype, info.count) for name, info in reader.topics().items()}
