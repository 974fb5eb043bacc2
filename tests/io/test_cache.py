"""pipeline.io.cache: what a cache entry is keyed on (a recording's bytes, the params its stage reads, its input
stage's key) and the hash memo that keeps a rerun from reading every recording."""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from pathlib import Path

import pytest
import xxhash

from pipeline.io.cache import RecordingCache, content_digest, recording_keys
from pipeline.params import load_params

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def params():
    return load_params(REPO / "params.yaml")


def test_a_recording_rewritten_in_place_with_its_old_size_and_mtime_is_hashed_again(tmp_path):
    """The hash memo (what keeps a rerun from reading every recording) goes by size, mtime, ctime and inode:
    a write always moves ctime, so same-size bytes with the mtime set back are still seen."""
    rec = tmp_path / "r.mcap"
    rec.write_bytes(b"a" * 1000)
    cache = RecordingCache(tmp_path / "cache")
    first = cache.content_digest(rec)
    cache.save_hashes()
    st = rec.stat()
    time.sleep(0.01)  # ctime has nanosecond resolution on Linux; only to leave the clock a tick (nothing timed)
    with open(rec, "r+b") as fh:
        fh.write(b"b")
    os.utime(rec, ns=(st.st_atime_ns, st.st_mtime_ns))
    again = RecordingCache(tmp_path / "cache")
    assert again.content_digest(rec) == content_digest(rec) != first
    rec2 = tmp_path / "s.mcap"
    rec2.write_bytes(b"a" * 1000)
    assert again.content_digest(rec2) == first  # the same bytes elsewhere: the same digest


def test_a_files_digest_is_its_xxh3_128_and_a_folders_goes_by_its_files_names_and_bytes_not_its_own_name(tmp_path):
    single = tmp_path / "r.mcap"
    single.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 9)
    assert content_digest(single) == xxhash.xxh3_128_hexdigest(single.read_bytes())
    bag = tmp_path / "bag_a"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_a_0.db3").write_bytes(b"SQLite format 3\0" + b"x" * 100)
    digest = content_digest(bag)
    shutil.copytree(bag, tmp_path / "renamed")
    assert content_digest(tmp_path / "renamed") == digest
    (tmp_path / "renamed" / "bag_a_0.db3").rename(tmp_path / "renamed" / "bag_b_0.db3")
    assert content_digest(tmp_path / "renamed") != digest  # a file's name is part of the folder's content
    (bag / "bag_a_0.db3").write_bytes(b"SQLite format 3\0" + b"y" * 100)
    assert content_digest(bag) != digest


def test_each_stages_key_changes_with_the_params_it_reads_and_with_its_input_stages_key(params):
    base = recording_keys("ab" * 32, params, "cd" * 32)
    assert set(base) == {"ingest", "sync", "locate"}
    assert base == recording_keys("ab" * 32, params, "cd" * 32)  # deterministic

    def changed(**sections) -> set[str]:
        keys = recording_keys("ab" * 32, params.replace(**sections), "cd" * 32)
        return {stage for stage in base if keys[stage].digest != base[stage].digest}

    assert changed(sync=dataclasses.replace(params.sync, max_joint_gap_s=0.2)) == {"sync"}
    assert changed(gate=dataclasses.replace(params.gate, allow_rmse=0.02)) == set()  # gate is not per recording
    assert changed(depth=dataclasses.replace(params.depth, window_px=params.depth.window_px + 2)) == {"locate"}
    # ingest pairs depth frames, so its tolerance is ingest's: sync and locate follow through their input
    assert changed(sync=dataclasses.replace(params.sync, depth_tolerance_s=0.01)) == {"ingest", "sync", "locate"}
    other_bytes = recording_keys("ef" * 32, params, "cd" * 32)
    other_robot = recording_keys("ab" * 32, params, "00" * 32)
    assert all(other_bytes[s].digest != base[s].digest for s in base)
    assert all(other_robot[s].digest != base[s].digest for s in base)  # the robot reaches every stage via ingest
    assert base["sync"].inputs == {"ingest": base["ingest"].digest}
    assert base["locate"].dirname == f"locate-{base['locate'].digest}"


def test_a_fifo_or_a_device_is_refused_not_read(tmp_path):
    """`armpipe run /dev/zero REC` or a FIFO named .mcap in a folder: the reader refuses it ("not a regular
    file"), and hashing it for the cache must not block on the FIFO's open or read /dev/zero forever (it hung
    the whole batch)."""
    import threading

    fifo = tmp_path / "a.mcap"
    os.mkfifo(fifo)
    outcome: list[BaseException] = []

    def digest() -> None:
        try:
            content_digest(fifo)
        except OSError as err:
            outcome.append(err)

    worker = threading.Thread(target=digest, daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive():
        with open(fifo, "wb"):  # a writer releases the blocked open (the read then ends at EOF)
            pass
        worker.join(10)
        pytest.fail("content_digest blocked opening a FIFO")
    assert len(outcome) == 1 and "not a regular file" in str(outcome[0])
    with pytest.raises(OSError, match="not a regular file"):
        content_digest("/dev/zero")
