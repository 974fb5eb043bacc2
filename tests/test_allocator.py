"""pipeline.allocator: chunk-sized buffers freed on a loader thread are reused, not mapped afresh each time."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.allocator import user_tuned

# Read every message of an MCAP of 4 MB zstd chunks (the bench recordings' size) with the reader's loader
# threads; print how many minor page faults that took.
_FAULTS = """
import resource, sys
from pipeline.allocator import keep_chunk_buffers
from pipeline.readers import open_recording
tuned = keep_chunk_buffers() if sys.argv[2] == "tune" else False
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
with open_recording(sys.argv[1]) as reader:
    read = sum(1 for _ in reader.raw_messages())
print(tuned, read, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""
MESSAGES = 120


@pytest.fixture(scope="module")
def big_chunks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mcap.writer import CompressionType, Writer

    path = tmp_path_factory.mktemp("allocator") / "big_chunks.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=4 << 20, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="armpipe-tests")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channel = writer.register_channel("/x", "cdr", schema)
        for i in range(MESSAGES):  # 1.5 MB each (a 640x480 rgb8 frame's size), compressing to almost nothing
            payload = bytes([i]) * 1_500_000
            data = b"\x00\x01\x00\x00" + len(payload).to_bytes(4, "little") + payload
            writer.add_message(channel, i * 10**7, data, i * 10**7)
        writer.finish()
    return path


glibc_only = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc's malloc only"
)


def _faults(path: Path, mode: str, **env: str) -> tuple[str, int]:
    environ = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES" and not k.startswith("MALLOC_")}
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS, str(path), mode],
        capture_output=True,
        text=True,
        check=True,
        env={**environ, **env},
    ).stdout.split()
    assert int(out[1]) == MESSAGES
    return out[0], int(out[2])


@glibc_only
def test_chunk_buffers_are_reused_once_tuned(big_chunks: Path) -> None:
    tuned, tuned_faults = _faults(big_chunks, "tune")
    plain, plain_faults = _faults(big_chunks, "plain")
    assert tuned == "True" and plain == "False"
    # measured: 19000-31000 faults untuned (chunk buffers mapped afresh and unmapped), about 9000 tuned (the
    # pages of the chunks in flight, touched once)
    assert tuned_faults < 0.75 * plain_faults


@glibc_only
def test_a_users_own_malloc_settings_are_left_alone(big_chunks: Path) -> None:
    tuned, _ = _faults(big_chunks, "tune", GLIBC_TUNABLES="glibc.malloc.arena_test=8")
    assert tuned == "False"


def test_user_settings_are_recognised() -> None:
    assert not user_tuned({})
    assert not user_tuned({"GLIBC_TUNABLES": "glibc.rtld.optional_static_tls=512"})
    assert user_tuned({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=1"})
    assert user_tuned({"MALLOC_MMAP_THRESHOLD_": "65536"})
