"""A growing archive through `armpipe run` with a cache (pipeline.io.cache, pipeline.run.reuse): a recording is
read again only when its bytes, its per-recording params or armpipe's code changed; what a rerun writes is
byte-identical to a fresh run's; a half-written, damaged or foreign cache entry is rebuilt, never trusted.
Reuse is proven by the cache's counters and log lines, never by time."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.io.cache import CHUNK_BYTES, FORMAT, HASHES_FILE, KEY_FILE, RecordingCache, content_digest
from pipeline.params import load_params
from pipeline.run.chain import run_batch
from pipeline.simulate import SimConfig, simulate_session

REPO = Path(__file__).resolve().parents[2]
COMPARED = ("samples.parquet", "splits/train.parquet", "splits/val.parquet", "splits/test.parquet", "qa/summary.json")


def _sim(path: Path, seed: int) -> Path:
    simulate_session(path, SimConfig(duration_s=2.0, seed=seed, width=320, height=240, color_encoding="jpeg",
                                     depth_background="backdrop"))  # fmt: skip
    path.with_name(path.stem + ".truth.parquet").unlink()
    return path


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("archive_sessions")
    return [_sim(d / f"lab_{i}.mcap", 40 + i) for i in range(4)]


@pytest.fixture(autouse=True)
def _in_process(monkeypatch):
    monkeypatch.setenv("ARMPIPE_WORKERS", "0")  # the recordings in this process: counters are this process's


@pytest.fixture(scope="module")
def params():
    return load_params(REPO / "params.yaml")


def _archive(tmp_path: Path, sessions: list[Path], n: int) -> Path:
    d = tmp_path / "recordings"
    d.mkdir(exist_ok=True)
    for s in sessions[:n]:
        if not (d / s.name).exists():
            shutil.copy2(s, d / s.name)
    return d


def _run(recs: Path, params, out: Path, cache: Path | None) -> RecordingCache | None:
    from pipeline.readers import find_recordings

    store: list[RecordingCache] = []
    import pipeline.run.chain as chain

    real = chain.RecordingCache

    def keep(root):
        c = real(root)
        store.append(c)
        return c

    chain.RecordingCache = keep
    try:
        run_batch(find_recordings([recs]), params, out, skip_train=True, cache=cache)
    finally:
        chain.RecordingCache = real
    return store[0] if store else None


def _same_outputs(a: Path, b: Path) -> None:
    for name in COMPARED:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_a_rerun_does_no_per_recording_work_and_one_new_recording_costs_only_itself(sessions, params, tmp_path, caplog):
    recs = _archive(tmp_path, sessions, 3)
    cache = tmp_path / "cache"
    first = _run(recs, params, tmp_path / "out", cache)
    assert first.stats["ingest_built"] == 3 and first.stats["ingest_reused"] == 0
    before = pd.read_parquet(tmp_path / "out/samples.parquet")

    with caplog.at_level(logging.INFO, logger="pipeline"):
        again = _run(recs, params, tmp_path / "out", cache)
    assert again.stats["ingest_reused"] == 3
    assert sum(v for k, v in again.stats.items() if k.endswith("_built")) == 0
    assert "3 of 3 recordings reused from the cache, 0 to process" in caplog.text

    _archive(tmp_path, sessions, 4)
    grown = _run(recs, params, tmp_path / "out", cache)
    assert (grown.stats["ingest_built"], grown.stats["ingest_reused"]) == (1, 3)
    fresh = tmp_path / "fresh"
    assert _run(recs, params, fresh, None) is None  # no cache at all: every recording processed in memory
    _same_outputs(tmp_path / "out", fresh)

    # the trajectories of the first three recordings keep their split when the fourth arrives
    after = pd.read_parquet(tmp_path / "out/samples.parquet")
    old = before[before["split"].notna()][["recording", "stamp_ns", "split"]]
    merged = old.merge(after[["recording", "stamp_ns", "split"]], on=["recording", "stamp_ns"], suffixes=("", "_new"))
    assert len(merged) == len(old) and (merged["split"] == merged["split_new"]).all()


def test_a_new_cache_files_each_entry_under_the_hash_computed_beside_the_processing(sessions, params, tmp_path):
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    assert not RecordingCache(cache).holds_entries()  # nothing to look up: hashing runs beside the processing
    first = _run(recs, params, tmp_path / "out", cache)
    assert first.holds_entries() and first.stats["ingest_built"] == 2
    digests = {content_digest(p) for p in sorted(recs.iterdir())}
    assert {d.name for d in (cache / FORMAT).iterdir() if d.is_dir()} == digests
    memo = json.loads((cache / FORMAT / HASHES_FILE).read_text(encoding="utf-8"))
    assert {digest for _, digest in memo.values()} == digests  # the memo kept: a rerun hashes nothing again


def test_a_renamed_recording_is_reused_and_named_by_its_new_name(sessions, params, tmp_path):
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    _run(recs, params, tmp_path / "out", cache)
    (recs / "lab_1.mcap").rename(recs / "lab_renamed.mcap")
    again = _run(recs, params, tmp_path / "out", cache)
    assert (again.stats["ingest_built"], again.stats["ingest_reused"]) == (0, 2)
    fresh = tmp_path / "fresh"
    _run(recs, params, fresh, None)
    _same_outputs(tmp_path / "out", fresh)
    assert set(pd.read_parquet(tmp_path / "out/samples.parquet")["recording"]) == {"lab_0", "lab_renamed"}


def test_an_edited_recording_is_processed_again(sessions, params, tmp_path):
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    _run(recs, params, tmp_path / "out", cache)
    shutil.copy2(sessions[3], recs / "lab_1.mcap")  # same name and place, other bytes
    os.utime(recs / "lab_1.mcap", ns=((recs / "lab_0.mcap").stat().st_mtime_ns,) * 2)
    again = _run(recs, params, tmp_path / "out", cache)
    assert (again.stats["ingest_built"], again.stats["ingest_reused"]) == (1, 1)
    fresh = tmp_path / "fresh"
    _run(recs, params, fresh, None)
    _same_outputs(tmp_path / "out", fresh)


def test_a_detect_param_reprocesses_every_recording_and_a_gate_param_none(sessions, params, tmp_path):
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    _run(recs, params, tmp_path / "out", cache)
    gate = params.replace(gate=dataclasses.replace(params.gate, allow_rmse=0.02))
    gated = _run(recs, gate, tmp_path / "out", cache)
    assert sum(v for k, v in gated.stats.items() if k.endswith("_built")) == 0
    assert gated.stats["ingest_reused"] == 2

    detect = params.replace(detect=dataclasses.replace(params.detect, min_confidence=0.45))
    detected = _run(recs, detect, tmp_path / "out2", cache)
    assert (detected.stats["ingest_built"], detected.stats["ingest_reused"]) == (2, 0)
    fresh = tmp_path / "fresh"
    _run(recs, detect, fresh, None)
    _same_outputs(tmp_path / "out2", fresh)


def test_pinning_the_references_reuses_the_calibrated_runs_entries(sessions, params, tmp_path):
    """The per-recording pass runs with the measured references before a calibration exists, so the defaults
    (calibrated) and a file pinning /tf_static, offset 0 and the nominal arm share every cache entry, and what
    the pinned run writes from them is a fresh pinned run's byte for byte."""
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    _run(recs, params, tmp_path / "calibrated", cache)
    pinned = params.replace(
        camera=dataclasses.replace(params.camera, source="tf_static"),
        sync=dataclasses.replace(params.sync, camera_time_offset_s=0.0),
        gate=dataclasses.replace(params.gate, model="nominal", allow_rmse=0.025),
    )
    again = _run(recs, pinned, tmp_path / "pinned", cache)
    assert sum(v for k, v in again.stats.items() if k.endswith("_built")) == 0
    assert again.stats["ingest_reused"] == 2
    _run(recs, pinned, tmp_path / "fresh", None)
    _same_outputs(tmp_path / "pinned", tmp_path / "fresh")
    assert not (tmp_path / "pinned" / "calibration").exists() and (tmp_path / "calibrated" / "calibration").is_dir()


def test_a_damaged_or_half_written_entry_is_rebuilt_never_used(sessions, params, tmp_path, caplog):
    recs = _archive(tmp_path, sessions, 2)
    cache = tmp_path / "cache"
    _run(recs, params, tmp_path / "out", cache)
    base = cache / FORMAT
    lab0 = next(d for d in (base / content_digest(recs / "lab_0.mcap")).iterdir() if d.name.startswith("ingest-"))
    frames = lab0 / "frames.parquet"
    data = bytearray(frames.read_bytes())
    data[len(data) // 2] ^= 0xFF  # a flipped byte: Parquet may not notice, the entry's hashes do
    frames.write_bytes(bytes(data))
    lab1 = next(d for d in (base / content_digest(recs / "lab_1.mcap")).iterdir() if d.name.startswith("ingest-"))
    (lab1 / KEY_FILE).unlink()  # what a writer killed before its key.json would leave (were it not renamed last)
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        again = _run(recs, params, tmp_path / "out", cache)
    assert (again.stats["ingest_built"], again.stats["ingest_reused"]) == (2, 0)
    assert "frames.parquet does not match its hash" in caplog.text
    assert "no readable key.json" in caplog.text
    fresh = tmp_path / "fresh"
    _run(recs, params, fresh, None)
    _same_outputs(tmp_path / "out", fresh)


def test_a_cache_of_another_armpipe_version_is_rebuilt_and_one_line_says_so(
    sessions, params, tmp_path, caplog, monkeypatch
):
    import pipeline

    recs = _archive(tmp_path, sessions, 3)
    cache = tmp_path / "cache"
    monkeypatch.setattr(pipeline, "__version__", "0.0.9")
    _run(recs, params, tmp_path / "old", cache)
    monkeypatch.undo()
    monkeypatch.setenv("ARMPIPE_WORKERS", "0")
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        again = _run(recs, params, tmp_path / "out", cache)
    assert (again.stats["ingest_built"], again.stats["ingest_reused"]) == (3, 0)
    lines = [r.getMessage() for r in caplog.records if "armpipe 0.0.9" in r.getMessage()]
    assert len(lines) == 1 and "3 entries written by armpipe 0.0.9" in lines[0], caplog.text
    # the old version's entries are gone: one entry per stage and recording remains
    for rec in (p for p in (cache / FORMAT).iterdir() if p.is_dir()):
        assert sorted(d.name.split("-")[0] for d in rec.iterdir()) == ["ingest", "locate", "sync"]


def test_a_cache_of_the_old_sha256_format_is_rebuilt_and_one_line_names_it(
    sessions, params, tmp_path, caplog, monkeypatch
):
    """Issue 24's cache (CACHE/v1, recordings and files keyed by SHA-256) can never be looked up by this armpipe
    (xxh3-128 keys under CACHE/v2): it is removed, every recording processed again, and one line says why."""
    import hashlib

    import pipeline.io.cache as cache_mod

    def sha256_of(path) -> str:
        h = hashlib.sha256()
        cache_mod._hash_file(Path(path), h)
        return h.hexdigest()

    recs = _archive(tmp_path, sessions, 3)
    cache = tmp_path / "cache"
    monkeypatch.setattr(cache_mod, "FORMAT", "v1")
    monkeypatch.setattr(cache_mod, "content_digest", sha256_of)
    monkeypatch.setattr(cache_mod, "file_digest", sha256_of)
    monkeypatch.setattr("pipeline.run.reuse.file_digest", sha256_of)
    old = _run(recs, params, tmp_path / "old", cache)
    monkeypatch.undo()
    monkeypatch.setenv("ARMPIPE_WORKERS", "0")
    assert old.stats["ingest_built"] == 3 and (cache / "v1" / HASHES_FILE).is_file()
    assert {d.name for d in (cache / "v1").iterdir() if d.is_dir()} == {sha256_of(p) for p in recs.iterdir()}
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        again = _run(recs, params, tmp_path / "out", cache)
    assert (again.stats["ingest_built"], again.stats["ingest_reused"]) == (3, 0)
    lines = [r.getMessage() for r in caplog.records if "cache format" in r.getMessage()]
    assert len(lines) == 1 and "9 entries of cache format v1 (this armpipe writes v2)" in lines[0], caplog.text
    assert sorted(p.name for p in cache.iterdir()) == [FORMAT]  # the old folder (and its hash memo) is gone
    assert {d.name for d in (cache / FORMAT).iterdir() if d.is_dir()} == {content_digest(p) for p in recs.iterdir()}
    _same_outputs(tmp_path / "out", tmp_path / "old")
    with caplog.at_level(logging.WARNING, logger="pipeline"):
        caplog.clear()
        third = _run(recs, params, tmp_path / "out", cache)
    assert third.stats["ingest_reused"] == 3 and "cache format" not in caplog.text


def test_the_digest_is_xxh3_128_of_the_bytes_whatever_the_chunking(tmp_path):
    """content_digest reads a large file through one reused buffer: the same digest as the whole bytes at once,
    at, below and above the chunk size; one byte changed anywhere changes it."""
    import numpy as np
    import xxhash

    data = np.random.default_rng(7).integers(0, 256, 2 * CHUNK_BYTES + 123, dtype=np.uint8).tobytes()
    for size in (0, 1000, CHUNK_BYTES, CHUNK_BYTES + 1, len(data)):
        f = tmp_path / f"r{size}.mcap"
        f.write_bytes(data[:size])
        assert content_digest(f) == xxhash.xxh3_128(data[:size]).hexdigest(), size
    f = tmp_path / f"r{len(data)}.mcap"
    edited = bytearray(data)
    edited[CHUNK_BYTES + 5] ^= 1  # in the second chunk
    f.write_bytes(bytes(edited))
    assert content_digest(f) != xxhash.xxh3_128(data).hexdigest()


def test_a_run_killed_mid_batch_is_completed_by_the_next_and_no_half_entry_is_used(sessions, tmp_path):
    recs = _archive(tmp_path, sessions, 4)
    out = tmp_path / "out"
    env = {**os.environ, "ARMPIPE_WORKERS": "0", "PYTHONPATH": str(REPO)}
    armpipe = [sys.executable, "-m", "pipeline.cli"]
    args = ["run", str(recs), "--skip-train", "--no-progress", "--params", str(REPO / "params.yaml")]
    proc = subprocess.Popen([*armpipe, *args, "--out", str(out)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    base = out / ".armpipe-cache" / FORMAT
    try:  # killed as soon as the first recording's entries are in: the others are being read or not yet
        while proc.poll() is None and not any(base.glob("*/locate-*/" + KEY_FILE)):
            time.sleep(0.02)  # polling a file, not timing anything
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    again = subprocess.run([*armpipe, "-v", *args, "--out", str(out)], env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert "recordings reused from the cache" in again.stderr
    assert not [p for p in base.glob("*/*") if ".tmp-" in p.name]  # the killed writer's temporaries are swept
    entries = list(base.glob("*/*"))
    assert len(entries) == 3 * 4 and all((entry / KEY_FILE).is_file() for entry in entries)
    fresh = tmp_path / "fresh"
    subprocess.run([*armpipe, *args, "--out", str(fresh), "--no-cache"], env=env, check=True, capture_output=True)
    _same_outputs(out, fresh)


def test_a_cache_entry_that_cannot_be_written_fails_its_recording_only(tmp_path, sessions, params, monkeypatch):
    """In this process each stage's output goes straight into its entry; a write that fails (disk full) is that
    recording's one-line failure, and the rest of the batch is processed and cached."""
    from pipeline.params import first_pass_params
    from pipeline.records import Failure, RecordingResult
    from pipeline.run.chain import process_batch

    real_put = RecordingCache.put
    cache = RecordingCache(tmp_path / "cache")
    recs = sessions[:2]
    first = first_pass_params(params)
    robot = params.load_robot()
    calls: list[str] = []

    def failing_put(self, key, write):
        calls.append(key.stage)
        if len(calls) == 4:  # the second recording's ingest entry
            raise OSError(28, "No space left on device")
        return real_put(self, key, write)

    monkeypatch.setattr(RecordingCache, "put", failing_put)
    ok, failed = process_batch(recs, first, robot, cache=cache)
    assert isinstance(ok, RecordingResult) and isinstance(failed, Failure)
    assert failed.error == f"{recs[1]}: cache: [Errno 28] No space left on device"
    assert calls == ["ingest", "sync", "locate", "ingest"]
    assert cache.stats["ingest_built"] == 1 and cache.stats["locate_built"] == 1
