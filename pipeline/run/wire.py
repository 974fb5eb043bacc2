"""What a cluster worker sends back: plain data (JSON and Arrow IPC bytes), checked on arrival.

Dask hands results back as pickles by default, and unpickling runs whatever a worker chose: a worker that
returns an object with a malicious ``__reduce__`` would run code in the client. armpipe's workers return
``bytes`` in this format instead, the client accepts only msgpack-framed data from the cluster (Dask's
``deserializers=["msgpack"]``), and :func:`decode_result` checks every part before anything uses it: the
header is JSON, every table is Arrow IPC with the expected schema, and the samples pass the samples schema.

Layout: ``MAGIC``, a 4-byte little-endian header length, the JSON header, then the tables' IPC streams at the
offsets the header lists.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.errors import DataError
from pipeline.io.frame import arrow_array, column_numpy, objects
from pipeline.io.summary import RecordingSummary
from pipeline.io.tables import CANDIDATE_COLUMNS, JOINT_COLUMNS, frame_from_table, load_schema, to_table
from pipeline.records import Failure, FrameEvidence, JointSamples, RecordingResult

MAGIC = b"ARMPIPE-RESULT-1\n"
MAX_HEADER_BYTES = 64 << 20

_EVIDENCE_SCHEMA = pa.schema(
    [
        ("frame_index", pa.int64()),
        ("crop", pa.binary()),
        ("crop_u0", pa.int64()),
        ("crop_v0", pa.int64()),
        ("thumbnail", pa.binary()),
        ("depth_window", pa.binary()),
        ("window_u0", pa.int64()),
        ("window_v0", pa.int64()),
    ]
)
_JOINTS_SCHEMA = pa.schema([("stamp_ns", pa.int64())] + [(c, pa.float64()) for c in JOINT_COLUMNS])
_OPTICAL_SCHEMA = pa.schema([("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64())])
# both lights of every frame (RecordingResult.led_candidates), a part only where a second light was seen
_CANDIDATES_SCHEMA = pa.schema(
    [(c, pa.bool_() if c.endswith("_occluded") else pa.float64()) for c in CANDIDATE_COLUMNS]
)


def _ipc(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def _table(data: bytes, what: str, schema: pa.Schema | None = None) -> pa.Table:
    try:
        table = pa.ipc.open_stream(pa.py_buffer(data)).read_all()
    except (pa.ArrowException, ValueError) as err:
        raise DataError(f"worker result: {what} is not an Arrow stream ({err})") from None
    if schema is not None and not table.schema.equals(schema):
        raise DataError(f"worker result: {what} has schema {table.schema}, expected {schema}")
    return table


def encode_result(result: RecordingResult | Failure) -> bytes:
    """A worker's result as bytes (see the module docstring)."""
    if isinstance(result, Failure):
        header: dict[str, Any] = {"kind": "failure", "recording": result.recording, "path": result.path,
                                  "error": result.error, "parts": []}  # fmt: skip
        return _pack(header, [])
    ev = result.evidence
    keys = sorted(ev)
    thumb_shapes = sorted({tuple(e.thumbnail.shape) for e in ev.values() if e.thumbnail is not None})
    if len(thumb_shapes) > 1:
        raise DataError("thumbnails of different sizes in one recording")
    evidence = pa.table(
        {
            "frame_index": _ints(keys),
            "crop": _bytes([ev[k].crop.tobytes() for k in keys]),
            "crop_u0": _ints([ev[k].crop_origin[0] for k in keys]),
            "crop_v0": _ints([ev[k].crop_origin[1] for k in keys]),
            "thumbnail": _bytes([b"" if ev[k].thumbnail is None else ev[k].thumbnail.tobytes() for k in keys]),
            "depth_window": _bytes(
                [
                    b"" if ev[k].depth_window_m is None else ev[k].depth_window_m.astype(np.float32).tobytes()
                    for k in keys
                ]
            ),
            "window_u0": _ints([ev[k].window_origin[0] for k in keys]),
            "window_v0": _ints([ev[k].window_origin[1] for k in keys]),
        },
        schema=_EVIDENCE_SCHEMA,
    )
    joints = result.joints
    joint_cols = {"stamp_ns": _ints(joints.stamp_ns)}
    for i, c in enumerate(JOINT_COLUMNS):
        joint_cols[c] = _floats(np.asarray(joints.positions, np.float64)[:, i])
    optical = np.asarray(result.led_optical_m, np.float64)
    parts = [
        ("samples", _ipc(to_table(result.samples, "samples"))),
        ("evidence", _ipc(evidence)),
        ("joints", _ipc(pa.table(joint_cols, schema=_JOINTS_SCHEMA))),
        (
            "led_optical",
            _ipc(pa.table({c: _floats(optical[:, i]) for i, c in enumerate("xyz")}, schema=_OPTICAL_SCHEMA)),
        ),
    ]
    if result.led_candidates is not None:
        cands = result.led_candidates
        columns = {
            c: arrow_array(np.asarray(cands[c], bool), pa.bool_()) if c.endswith("_occluded") else _floats(cands[c])
            for c in CANDIDATE_COLUMNS
        }
        parts.append(("led_candidates", _ipc(pa.table(columns, schema=_CANDIDATES_SCHEMA))))
    header = {
        "kind": "result",
        "recording": result.recording,
        "summary": result.summary.to_dict(),
        "thumbnail_shape": list(thumb_shapes[0]) if thumb_shapes else [],
        "thumbnail_scale": next((e.thumbnail_scale for e in ev.values()), 0.125),
    }
    return _pack(header, parts)


def _ints(values: Any) -> pa.Array:
    return arrow_array(np.asarray(values, dtype=np.int64), pa.int64())


def _floats(values: Any) -> pa.Array:
    return arrow_array(np.asarray(values, dtype=np.float64), pa.float64())


def _bytes(values: list[bytes]) -> pa.Array:
    return arrow_array(objects(values), pa.binary())


def _pack(header: dict[str, Any], parts: list[tuple[str, bytes]]) -> bytes:
    offset = 0
    header["parts"] = []
    for name, data in parts:
        header["parts"].append({"name": name, "offset": offset, "length": len(data)})
        offset += len(data)
    text = json.dumps(header, sort_keys=True, allow_nan=False).encode("utf-8")
    return MAGIC + struct.pack("<I", len(text)) + text + b"".join(data for _, data in parts)


def _unpack(data: Any, kinds: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The header and the named parts of a worker's bytes; :class:`DataError` for anything that is not that."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DataError(f"worker result is a {type(data).__name__}, not bytes")
    data = bytes(data)
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise DataError("worker result does not start with armpipe's marker")
    (n,) = struct.unpack_from("<I", data, len(MAGIC))
    start = len(MAGIC) + 4
    if n > MAX_HEADER_BYTES or start + n > len(data):
        raise DataError("worker result's header length is out of range")
    try:
        header = json.loads(data[start : start + n])
    except ValueError as err:
        raise DataError(f"worker result's header is not JSON ({err})") from None
    if not isinstance(header, dict) or header.get("kind") not in kinds:
        raise DataError("worker result's header has no kind")
    body = data[start + n :]
    parts: dict[str, bytes] = {}
    for part in header.get("parts", []):
        off, length = int(part["offset"]), int(part["length"])
        if off < 0 or length < 0 or off + length > len(body):
            raise DataError(f"worker result part {part.get('name')} is out of range")
        parts[str(part["name"])] = body[off : off + length]
    return header, parts


def _failure(header: dict[str, Any]) -> Failure:
    fields = [header.get(k) for k in ("recording", "path", "error")]
    if not all(isinstance(f, str) for f in fields):
        raise DataError("worker failure lacks its recording, path or error")
    return Failure(*fields)


def encode_entries(entries: dict[str, dict[str, bytes]] | Failure) -> bytes:
    """A cluster worker's per-recording stage outputs (``{stage: {file name: bytes}}``, pipeline.io.cache's
    entry files) as bytes; the client writes them into its cache, where they are read as any entry is."""
    if isinstance(entries, Failure):
        return encode_result(entries)
    parts = [
        (f"{stage}/{name}", data) for stage, files in sorted(entries.items()) for name, data in sorted(files.items())
    ]
    return _pack({"kind": "entries"}, parts)


def decode_entries(data: Any) -> dict[str, dict[str, bytes]] | Failure:
    header, parts = _unpack(data, ("entries", "failure"))
    if header["kind"] == "failure":
        return _failure(header)
    out: dict[str, dict[str, bytes]] = {}
    for full, blob in parts.items():
        stage, _, name = full.partition("/")
        if not stage or not name or "/" in name or name.startswith(".") or stage.startswith("."):
            raise DataError(f"worker result part {full!r} is not stage/file")
        out.setdefault(stage, {})[name] = blob
    return out


def decode_result(data: Any) -> RecordingResult | Failure:
    """Check and rebuild a worker's result; :class:`DataError` for anything that is not one."""
    header, parts = _unpack(data, ("result", "failure"))
    if header["kind"] == "failure":
        return _failure(header)
    missing = {"samples", "evidence", "joints", "led_optical"} - set(parts)
    if missing:
        raise DataError(f"worker result lacks {sorted(missing)}")
    recording, summary = header.get("recording"), header.get("summary")
    if not isinstance(recording, str) or not isinstance(summary, dict):
        raise DataError("worker result lacks its recording name or summary")
    try:
        summary = RecordingSummary.from_dict(summary, where="summary")
    except ValueError as err:
        raise DataError(f"worker result's summary does not match schemas/summary.yaml: {err}") from None
    samples_table = _table(parts["samples"], "samples", load_schema("samples").arrow())
    samples = frame_from_table(samples_table, "samples")
    to_table(samples, "samples")  # statuses, nulls, columns: the samples schema's own checks
    if not (samples["recording"] == recording).all():
        raise DataError(f"worker result for {recording!r} holds rows of another recording")
    joints = _table(parts["joints"], "joints", _JOINTS_SCHEMA)
    optical = _table(parts["led_optical"], "led_optical", _OPTICAL_SCHEMA)
    if optical.num_rows != len(samples):
        raise DataError("worker result: led_optical rows do not match the samples")
    evidence = _evidence(_table(parts["evidence"], "evidence", _EVIDENCE_SCHEMA), header)
    candidates = None
    if "led_candidates" in parts:
        cand_table = _table(parts["led_candidates"], "led_candidates", _CANDIDATES_SCHEMA)
        if cand_table.num_rows != len(samples):
            raise DataError("worker result: led_candidates rows do not match the samples")
        candidates = frame_from_table(cand_table)
    return RecordingResult(
        recording=recording,
        samples=samples,
        summary=summary,
        evidence=evidence,
        joints=JointSamples(
            stamp_ns=column_numpy(joints.column("stamp_ns")),
            positions=np.column_stack([column_numpy(joints.column(c)) for c in JOINT_COLUMNS]),
        ),
        led_optical_m=np.column_stack([column_numpy(optical.column(c)) for c in ("x", "y", "z")]),
        led_candidates=candidates,
    )


def _evidence(table: pa.Table, header: dict[str, Any]) -> dict[int, FrameEvidence]:
    from pipeline.ingest.evidence import CROP_PX, WINDOW_HALF_PX

    shape = tuple(int(v) for v in header.get("thumbnail_shape", []))
    side = 2 * WINDOW_HALF_PX + 1
    out: dict[int, FrameEvidence] = {}
    cols = {name: table.column(name).to_pylist() for name in table.column_names}
    for i, idx in enumerate(cols["frame_index"]):
        crop, thumb, window = cols["crop"][i], cols["thumbnail"][i], cols["depth_window"][i]
        if len(crop) != CROP_PX * CROP_PX * 3:
            raise DataError("worker result: a crop of the wrong size")
        if thumb and (len(shape) != 3 or len(thumb) != shape[0] * shape[1] * shape[2]):
            raise DataError("worker result: a thumbnail of the wrong size")
        if window and len(window) != side * side * 4:
            raise DataError("worker result: a depth window of the wrong size")
        out[int(idx)] = FrameEvidence(
            crop=np.frombuffer(crop, np.uint8).reshape(CROP_PX, CROP_PX, 3),
            crop_origin=(int(cols["crop_u0"][i]), int(cols["crop_v0"][i])),
            thumbnail=np.frombuffer(thumb, np.uint8).reshape(shape) if thumb else None,
            thumbnail_scale=float(header.get("thumbnail_scale", 0.125)),
            depth_window_m=np.frombuffer(window, np.float32).reshape(side, side) if window else None,
            window_origin=(int(cols["window_u0"][i]), int(cols["window_v0"][i])),
        )
    return out
