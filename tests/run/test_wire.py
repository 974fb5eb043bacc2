"""pipeline.run.wire: a worker's result and cache entries as plain bytes: they decode to what was encoded, and
anything else (a tampered header, a missing or mismatched part, rows of another recording) is refused."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from frames import pandas_of

from pipeline.errors import DataError
from pipeline.records import Failure
from pipeline.run.wire import MAGIC, _pack, _unpack, decode_entries, decode_result, encode_entries, encode_result
from pipeline.simulate import SimConfig, simulate_session

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    """One small simulated session."""
    path = tmp_path_factory.mktemp("wire") / "lab_a.mcap"
    simulate_session(path, SimConfig(duration_s=2.0, seed=31, width=160, height=120))
    return [path]


@pytest.fixture(scope="module")
def encoded(recordings) -> bytes:
    from pipeline.params import load_params
    from pipeline.run.recording import process_one

    params = load_params(REPO / "params.yaml")
    return encode_result(process_one(str(recordings[0]), params, params.load_robot()))


def test_results_survive_the_wire_unchanged(recordings):
    """What a worker encodes decodes to the same samples, summary and evidence."""
    import numpy as np
    import pyarrow as pa

    from pipeline.io.tables import to_table
    from pipeline.params import load_params
    from pipeline.run.recording import process_one
    from pipeline.run.wire import decode_result, encode_result

    params = load_params(REPO / "params.yaml")
    result = process_one(str(recordings[0]), params, params.load_robot())
    back = decode_result(encode_result(result))
    # the same Arrow table once through the samples schema (NaN rows compared as equal)
    sink_a, sink_b = (pa.BufferOutputStream() for _ in range(2))
    for sink, frame in ((sink_a, back.samples), (sink_b, result.samples)):
        with pa.ipc.new_stream(sink, to_table(frame, "samples").schema) as writer:
            writer.write_table(to_table(frame, "samples"))
    assert sink_a.getvalue().to_pybytes() == sink_b.getvalue().to_pybytes()
    assert back.summary == result.summary
    assert sorted(back.evidence) == sorted(result.evidence)
    k = sorted(result.evidence)[0]
    assert np.array_equal(back.evidence[k].crop, result.evidence[k].crop)
    assert np.array_equal(back.joints.positions, result.joints.positions)
    assert np.array_equal(back.led_optical_m, result.led_optical_m, equal_nan=True)


def _tampered(encoded: bytes, change) -> bytes:
    header, parts = _unpack(encoded, ("result",))
    parts = dict(parts)
    change(header, parts)
    return _pack(header, list(parts.items()))


def test_a_tampered_result_is_refused_naming_what_is_wrong(encoded):
    assert isinstance(decode_result(_tampered(encoded, lambda h, p: None)), type(decode_result(encoded)))
    cases = [
        (lambda h, p: h.update(recording="other"), "holds rows of another recording"),
        (lambda h, p: p.pop("led_optical"), r"lacks \['led_optical'\]"),
        (lambda h, p: p.update(joints=p["led_optical"]), "joints has schema"),
        (lambda h, p: p.update(samples=b"\x00" * 64), "samples is not an Arrow stream"),
        (lambda h, p: h.pop("summary"), "lacks its recording name or summary"),
        (lambda h, p: h.update(thumbnail_shape=[1, 2, 3]), "a thumbnail of the wrong size"),
    ]
    for change, message in cases:
        with pytest.raises(DataError, match=message):
            decode_result(_tampered(encoded, change))


def test_bytes_that_are_not_a_well_formed_result_are_refused():
    def framed(text: bytes) -> bytes:
        return MAGIC + struct.pack("<I", len(text)) + text

    cases = [
        ("result", "is a str, not bytes"),
        (b"ARMPIPE-RESULT-0\n" + b"\0" * 8, "does not start with armpipe's marker"),
        (MAGIC + struct.pack("<I", 1000) + b"{}", "header length is out of range"),
        (framed(b"{not json"), "header is not JSON"),
        (framed(b'{"kind": "pickle"}'), "header has no kind"),
        (framed(json.dumps({"kind": "result", "parts": [{"name": "samples", "offset": 0, "length": 9}]}).encode()),
         "part samples is out of range"),
        (framed(b'{"kind": "failure", "recording": "r", "parts": []}'), "lacks its recording, path or error"),
    ]  # fmt: skip
    for data, message in cases:
        with pytest.raises(DataError, match=message):
            decode_result(data)


def test_failures_and_cache_entries_round_trip():
    failure = Failure("lab_x", "/data/lab_x.mcap", "lab_x.mcap: not a recording (bad magic)")
    assert decode_result(encode_result(failure)) == failure
    assert decode_entries(encode_entries(failure)) == failure
    entries = {
        "ingest": {"meta.json": b'{"a": 1}', "frames.parquet": bytes(range(256)) * 4},
        "sync": {"table.parquet": b"PAR1...", "figures.json": b"{}"},
        "locate": {},
    }
    back = decode_entries(encode_entries(entries))
    assert back == {k: v for k, v in entries.items() if v}  # a stage without files sends nothing
    with pytest.raises(DataError):
        decode_result(encode_entries(entries))  # entries are not a result


def test_both_lights_of_every_frame_survive_the_wire(recordings):
    """A result holding the candidates of a second light (RecordingResult.led_candidates, what the gate's
    calibrated check reads) decodes to the same table; rows that do not match the samples are refused."""
    import dataclasses

    import numpy as np
    import pandas as pd

    from pipeline.io.tables import CANDIDATE_COLUMNS
    from pipeline.params import load_params
    from pipeline.run.recording import process_one

    params = load_params(REPO / "params.yaml")
    result = process_one(str(recordings[0]), params, params.load_robot())
    assert result.led_candidates is None and decode_result(encode_result(result)).led_candidates is None
    n = len(result.samples)
    rng = np.random.default_rng(5)
    cands = pd.DataFrame(
        {c: rng.random(n) < 0.3 if c.endswith("_occluded") else rng.normal(size=n) for c in CANDIDATE_COLUMNS}
    )
    cands.loc[::4, "cand_b_u"] = np.nan
    back = decode_result(encode_result(dataclasses.replace(result, led_candidates=cands)))
    pd.testing.assert_frame_equal(pandas_of(back.led_candidates), cands)
    short = dataclasses.replace(result, led_candidates=cands.iloc[:-1].reset_index(drop=True))
    with pytest.raises(DataError, match="led_candidates rows do not match"):
        decode_result(encode_result(short))
