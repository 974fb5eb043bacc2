"""A Dask cluster for ``armpipe run --cluster``: the scheduler checked before connecting, TLS, and results that
cross the wire as plain data (pipeline.run.wire), never pickles."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import ConfigError, PipelineError
from pipeline.geometry.robot import Robot
from pipeline.params import Params
from pipeline.records import Failure, RecordingResult
from pipeline.run.recording import build_entries, process_one

CONNECT_TIMEOUT_S = 10.0  # for the Dask scheduler to answer


@dataclass(frozen=True)
class ClusterTLS:
    """Certificates for a ``tls://`` scheduler (Dask's ``distributed.security.Security``)."""

    ca_file: Path | None = None
    cert: Path | None = None
    key: Path | None = None

    def security(self):
        from distributed.security import Security

        for name, path in (("--tls-ca-file", self.ca_file), ("--tls-cert", self.cert), ("--tls-key", self.key)):
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"{name} {path}: no such file")
        return Security(
            tls_ca_file=str(self.ca_file) if self.ca_file else None,
            tls_client_cert=str(self.cert) if self.cert else None,
            tls_client_key=str(self.key) if self.key else None,
            require_encryption=True,
        )


def _check_scheduler(cluster: str) -> None:
    """Fail at once, in one line, for an address that is malformed or where nothing listens.

    Without this, a malformed address makes ``Client`` raise half-built (its ``__del__`` then hangs and
    prints a traceback) and a closed port takes the whole connect timeout to report.
    """
    from distributed.comm.addressing import get_address_host_port, parse_address
    from distributed.comm.registry import backends

    scheme, _ = parse_address(cluster)
    if scheme not in backends:
        raise ConfigError(f"--cluster {cluster}: unknown scheme {scheme!r} (expected tcp://HOST:PORT)")
    if scheme not in ("tcp", "tls"):
        return
    try:
        host, port = get_address_host_port(cluster)
    except ValueError as err:
        raise ConfigError(f"--cluster {cluster}: not a scheduler address ({err}; expected tcp://HOST:PORT)") from None
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        reason = err.strerror or str(err) or type(err).__name__
        raise PipelineError(f"cannot connect to Dask scheduler at {cluster} ({reason})") from None


class _ClientPool:
    """Submits to a Dask client with its own futures: a result the client refuses to deserialize (anything a
    worker sends pickled) raises from ``result()`` instead of leaving an executor future waiting forever."""

    def __init__(self, client) -> None:
        self.client = client

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def as_completed(self, futures):
        """In submission order (distributed's own as_completed needs a default client, which armpipe does not
        install); each ``result()`` waits for its recording."""
        return list(futures)


@contextmanager
def cluster_pool(cluster: str, tls: ClusterTLS | None = None) -> Iterator[_ClientPool]:
    """A client of the scheduler at ``cluster`` for the duration of the block (closed after it)."""
    try:
        from distributed import Client
    except ImportError as err:  # pragma: no cover - dask is a hard dependency
        raise PipelineError("--cluster needs dask[distributed]: pip install 'dask[distributed]'") from err
    _check_scheduler(cluster)
    if cluster.startswith("tls://") and tls is None:
        raise ConfigError(f"--cluster {cluster}: a tls:// scheduler needs --tls-ca-file, --tls-cert and --tls-key")
    security = tls.security() if tls is not None else None
    try:
        # results come back as bytes (pipeline.run.wire): refuse anything a worker sends pickled
        client = Client(
            cluster, timeout=CONNECT_TIMEOUT_S, set_as_default=False, deserializers=["msgpack"], security=security
        )
    except (OSError, TimeoutError, ValueError) as err:
        raise PipelineError(f"cannot connect to Dask scheduler at {cluster} ({err})") from None
    try:
        yield _ClientPool(client)
    finally:
        client.close()


def process_one_wire(path: str, params: Params, robot: Robot, threads: int = 2) -> bytes:
    """What a cluster worker runs: :func:`process_one`, its result as plain bytes (pipeline.run.wire)."""
    from pipeline.run.wire import encode_result

    return encode_result(process_one(path, params, robot, threads))


def checked_result(data: object) -> RecordingResult | Failure:
    from pipeline.run.wire import decode_result

    return decode_result(data)


def build_entries_wire(path: str, params: Params, robot: Robot, threads: int = 2) -> bytes:
    """What a cluster worker runs for a recording the client's cache lacks: :func:`build_entries`, as plain
    bytes (pipeline.run.wire); the client writes them into its cache."""
    from pipeline.run.wire import encode_entries

    return encode_entries(build_entries(path, params, robot, threads))


def checked_entries(data: object) -> dict[str, dict[str, bytes]] | Failure:
    from pipeline.run.wire import decode_entries

    return decode_entries(data)
