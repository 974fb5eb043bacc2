"""pipeline.io.frame: the stages' numpy columns and their Arrow conversions, which must give the bytes pyarrow's
own converters give (every written table goes through them) without importing pandas."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipeline.io.frame import Frame, arrow_array, as_frame, column_numpy, isnull, nullable_ints

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("typ", "values", "null"),
    [
        (pa.float64(), np.array([1.5, np.nan, -0.0, np.inf]), np.array([False, True, False, False])),
        (pa.int64(), np.array([2**62, -3, 0], dtype=np.int64), np.array([False, True, False])),
        (pa.int32(), np.arange(70, dtype=np.int32), None),
        (pa.bool_(), np.arange(19) % 3 == 0, None),
        (pa.string(), np.array(["a", None, "ünïcode", ""], dtype=object), np.array([False, True, False, False])),
        (pa.binary(), np.array([b"\x00\x01", b"", b"xyz"], dtype=object), None),
        (pa.string(), np.array([], dtype=object), None),
    ],
)
def test_arrays_are_pyarrows_own_and_read_back_unchanged(typ, values, null):
    ours = arrow_array(values, typ, null)
    ours.validate(full=True)
    listed = [None if null is not None and null[i] else v for i, v in enumerate(values.tolist())]
    assert ours.equals(pa.array(listed, type=typ))
    back = column_numpy(pa.chunked_array([ours[:1], ours[1:]], type=typ))  # chunks and an offset
    if pa.types.is_integer(typ) and null is not None:
        np.testing.assert_array_equal(np.ma.getmaskarray(back), null)
        np.testing.assert_array_equal(np.ma.getdata(back)[~null], values[~null])
    elif typ == pa.float64() and null is not None:
        np.testing.assert_array_equal(np.isnan(back), np.isnan(values) | null)
    else:
        assert back.tolist() == listed


def test_nan_in_a_column_without_nulls_stays_a_value():
    ours = arrow_array(np.array([1.5, np.nan]), pa.float64())
    assert ours.null_count == 0 and ours.to_pylist()[0] == 1.5 and np.isnan(ours.to_pylist()[1])


def test_a_frame_takes_rows_concatenates_and_keeps_nullable_ints_exact():
    stamps = nullable_ints(np.array([1_700_000_000_000_000_001, 7, 9]), np.array([False, True, False]))
    frame = Frame({"recording": "r", "stamp_ns": stamps, "x": np.array([0.5, np.nan, 2.0])})
    assert frame["recording"].tolist() == ["r", "r", "r"] and frame["recording"].dtype == object
    both = Frame.concat([frame, frame.take([2, 0])])
    assert len(both) == 5 and isinstance(both["stamp_ns"], np.ma.MaskedArray)
    big = 1_700_000_000_000_000_001
    assert np.ma.getdata(both["stamp_ns"])[[0, 3, 4]].tolist() == [big, 9, big]
    assert isnull(both["stamp_ns"]).tolist() == [False, True, False, False, False]
    assert isnull(both["x"]).tolist() == [False, True, False, False, False]
    assert len(frame.take([])) == 0 and len(frame.take(np.array([True, False, True]))) == 2
    with pytest.raises(ValueError, match="for a frame of 3 rows"):
        frame["x"] = np.array([1.0, 2.0])


def test_a_dataframe_comes_in_and_goes_out_as_pandas_reads_the_file(tmp_path):
    import pandas as pd

    df = pd.DataFrame(
        {
            "stamp_ns": pd.array([1_700_000_000_000_000_001, None], dtype="Int64"),
            "name": pd.array(["a", None], dtype=object),
            "v": [1.0, np.nan],
        }
    )
    frame = as_frame(df)
    assert np.ma.getdata(frame["stamp_ns"])[0] == 1_700_000_000_000_000_001 and isnull(frame["stamp_ns"])[1]
    back = frame.to_pandas()
    assert str(back["stamp_ns"].dtype) == "Int64" and back["stamp_ns"].iloc[0] == 1_700_000_000_000_000_001
    assert back["name"].iloc[0] == "a" and pd.isna(back["name"].iloc[1]) and np.isnan(back["v"].iloc[1])


def test_the_conversions_import_no_pandas():
    code = (
        "import sys, numpy as np, pyarrow as pa\n"
        "from pipeline.io.frame import arrow_array, column_numpy\n"
        "a = arrow_array(np.array(['x', None], dtype=object), pa.string(), np.array([False, True]))\n"
        "column_numpy(pa.chunked_array([arrow_array(np.arange(3.0), pa.float64())]))\n"
        "column_numpy(a)\n"
        "assert 'pandas' not in sys.modules, 'pandas imported'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
