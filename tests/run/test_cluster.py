"""`armpipe run --cluster`: the per-recording work on a real Dask cluster (a scheduler and two worker
processes on loopback) gives the same files as a local run; a bad or unreachable scheduler address
ends in one line and a non-zero exit."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.simulate import SimConfig, simulate_session

distributed = pytest.importorskip("distributed")

REPO = Path(__file__).resolve().parents[2]
ARMPIPE = [sys.executable, "-m", "pipeline.cli"]
COMPARED = ("samples.parquet", "splits/train.parquet", "splits/val.parquet", "splits/test.parquet", "qa/summary.json")


def _run(args: list, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*ARMPIPE, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    """Four small sessions in three formats."""
    d = tmp_path_factory.mktemp("dask_recordings")
    configs = {
        "lab_a.mcap": SimConfig(duration_s=3.0, seed=31, width=160, height=120),
        "lab_b.mcap": SimConfig(duration_s=3.0, seed=32, width=160, height=120, color_encoding="jpeg"),
        "lab_c.bag": SimConfig(duration_s=3.0, seed=33, width=160, height=120, fmt="bag"),
        "lab_d": SimConfig(duration_s=3.0, seed=34, width=160, height=120, fmt="rosbag2"),
    }
    for name, config in configs.items():
        simulate_session(d / name, config)
    return [d / name for name in configs]


@pytest.fixture(scope="module")
def cluster():
    """A scheduler in this process and two single-threaded worker processes, all on 127.0.0.1."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as local_cluster:
        yield local_cluster


def test_a_run_on_a_dask_cluster_writes_the_same_files_as_a_local_run(recordings, cluster, tmp_path):
    local = _run(["run", *recordings, "--out", tmp_path / "local", "--skip-train", "--no-progress"])
    assert local.returncode == 0, local.stderr
    remote = _run(
        ["run", *recordings, "--out", tmp_path / "dask", "--skip-train", "--no-progress", "--cluster",
         cluster.scheduler_address]
    )  # fmt: skip
    assert remote.returncode == 0, remote.stderr
    assert "build_entries_wire" in cluster.scheduler.task_prefixes  # the recordings really went to the workers
    for name in COMPARED:
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name


def test_on_a_cluster_the_client_checks_its_cache_first_and_submits_only_what_it_lacks(recordings, cluster, tmp_path):
    """The entries the workers sent back are in the client's cache: a rerun submits nothing, and a rerun with
    one more recording submits that one; the files are those of a local run without any cache."""
    first, more = recordings[:3], recordings
    args = ["--out", tmp_path / "dask", "--skip-train", "--no-progress", "--cluster", cluster.scheduler_address]
    assert _run(["run", *first, *args]).returncode == 0
    again = _run(["-v", "run", *first, *args])
    assert again.returncode == 0, again.stderr
    assert "3 of 3 recordings reused from the cache, 0 to process" in again.stderr
    grown = _run(["-v", "run", *more, *args])
    assert grown.returncode == 0, grown.stderr
    assert "3 of 4 recordings reused from the cache, 1 to process" in grown.stderr
    local = _run(["run", *more, "--out", tmp_path / "local", "--skip-train", "--no-progress", "--no-cache"])
    assert local.returncode == 0, local.stderr
    for name in COMPARED:
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("tcp://127.0.0.1:{closed_port}", "cannot connect to Dask scheduler"),
        ("tcp://127.0.0.1", "not a scheduler address"),
        ("http://127.0.0.1:8786", "unknown scheme"),
    ],
    ids=["closed-port", "no-port", "http-scheme"],
)
def test_an_unusable_cluster_address_ends_in_one_line_and_a_non_zero_exit(recordings, tmp_path, address, says):
    address = address.format(closed_port=_closed_port())  # chosen at run time: test ids stay the same on every worker
    res = _run(["run", recordings[0], "--out", tmp_path / "out", "--skip-train", "--no-progress", "--cluster", address])
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and address in lines[0], res.stderr
    assert not (tmp_path / "out" / "samples.parquet").exists()


class _Evil:
    """What a hostile worker could return: unpickling it runs a command."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def _hostile_worker_result(marker: str):
    return _Evil(marker)


def test_a_worker_cannot_run_code_in_the_client(cluster, tmp_path, monkeypatch):
    """The client accepts only plain data from workers: a pickled object with a malicious __reduce__ is refused
    (without armpipe's msgpack-only client it runs os.system here), and bytes that are not armpipe's result
    format are refused by the decoder."""
    from pipeline.errors import DataError
    from pipeline.records import Failure
    from pipeline.run import chain as orchestrate
    from pipeline.run.wire import decode_result, encode_result

    marker = tmp_path / "pwned"
    with orchestrate._executor(cluster.scheduler_address, 1) as pool:
        fut = pool.submit(_hostile_worker_result, str(marker))
        # distributed's refusal: the worker could only send the result pickled, and the client deserialises msgpack
        with pytest.raises(TypeError, match=r"only able to deserialize data with \['msgpack'\]"):
            fut.result(timeout=120)
    assert not marker.exists()
    for junk in (b"not armpipe", encode_result(Failure("r", "p", "e"))[:10], 42):
        with pytest.raises(DataError):
            decode_result(junk)
    from pipeline.run.wire import _pack, decode_entries, encode_entries

    assert decode_entries(encode_entries({"ingest": {"meta.json": b"{}"}})) == {"ingest": {"meta.json": b"{}"}}
    for junk in (b"not armpipe", _pack({"kind": "entries"}, [("../../etc/passwd", b"x")]), 42):
        with pytest.raises(DataError):
            decode_entries(junk)


def test_a_tls_scheduler_is_used_with_certificate_files_and_refused_without(recordings, tmp_path):
    """tls:// with --tls-* files (a scheduler and worker with temporary credentials on loopback); without
    them the run stops at once in one line."""
    from distributed.security import Security

    from pipeline.errors import ConfigError
    from pipeline.params import load_params
    from pipeline.records import RecordingResult
    from pipeline.run.chain import ClusterTLS, process_batch

    security = Security.temporary()
    files = {}
    for name, pem in (
        ("ca", security.tls_ca_file),
        ("cert", security.tls_client_cert),
        ("key", security.tls_client_key),
    ):
        files[name] = tmp_path / f"{name}.pem"
        files[name].write_text(pem)
    params = load_params(REPO / "params.yaml")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
        protocol="tls", security=security,
    ) as tls_cluster:  # fmt: skip
        address = tls_cluster.scheduler_address
        assert address.startswith("tls://")
        tls = ClusterTLS(files["ca"], files["cert"], files["key"])
        (result,) = process_batch([recordings[0]], params, params.load_robot(), cluster=address, tls=tls)
        assert isinstance(result, RecordingResult) and len(result.samples) > 0
        with pytest.raises(ConfigError, match="needs --tls-ca-file"):
            process_batch([recordings[0]], params, params.load_robot(), cluster=address)
