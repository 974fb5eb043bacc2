"""Columns by name: the in-memory form of armpipe's tables between and inside the stages, without pandas.

A :class:`Frame` is an ordered mapping of column name -> numpy array, every array of the frame's length. Missing
values are what the schema code (pipeline.io.tables) writes as Parquet nulls and reads back:

- float columns: NaN;
- string and binary columns: object arrays holding None;
- nullable integer columns (``depth_stamp_ns``, ``trajectory_id``): ``numpy.ma.MaskedArray`` of int64 (or
  int32), masked where missing (exact integers: a nanosecond stamp does not survive float64).

``frame["x"]`` is the array itself; ``frame[["x", "y"]]`` a frame of those columns; :meth:`Frame.values` the
columns stacked as a 2-D array. pandas is imported by no part of this module: a user who wants a DataFrame asks
for one (pipeline.io.store.read_frame_pandas, :meth:`Frame.to_pandas`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np


class Frame:
    """Equal-length numpy columns by name, in insertion order (see the module's docstring for missing values)."""

    __slots__ = ("_cols", "_n")

    def __init__(self, columns: Mapping[str, Any] | None = None, length: int | None = None) -> None:
        self._cols: dict[str, np.ndarray] = {}
        items = dict(columns or {})
        if length is None:
            sized = [len(v) for v in items.values() if _is_array_like(v)]
            length = sized[0] if sized else 0
        self._n = int(length)
        for name, values in items.items():
            self[name] = values

    # --- mapping --------------------------------------------------------------------------------------
    @property
    def columns(self) -> list[str]:
        return list(self._cols)

    def __len__(self) -> int:
        return self._n

    def __contains__(self, name: object) -> bool:
        return name in self._cols

    def __iter__(self) -> Iterator[str]:
        return iter(self._cols)

    @property
    def empty(self) -> bool:
        return self._n == 0

    def __getitem__(self, key: str | Sequence[str]) -> Any:
        if isinstance(key, str):
            try:
                return self._cols[key]
            except KeyError:
                raise KeyError(key) from None
        return Frame({k: self._cols[k] for k in key}, length=self._n)

    def get(self, name: str, default: Any = None) -> Any:
        return self._cols.get(name, default)

    def __setitem__(self, name: str, values: Any) -> None:
        if _is_array_like(values):
            arr = values if isinstance(values, np.ndarray) else np.asarray(values)
            if arr.dtype.kind in "SUO" and not isinstance(values, np.ndarray):  # str / bytes / None: objects
                arr = objects(values)
            elif arr.dtype.kind == "U":  # strings as Python objects, as read back from Parquet
                arr = arr.astype(object)
            if arr.ndim != 1 or len(arr) != self._n:
                raise ValueError(f"column {name!r}: {arr.shape} values for a frame of {self._n} rows")
        else:  # a scalar: the same value on every row (a string or None as an object column)
            dtype = object if values is None or isinstance(values, str | bytes) else None
            arr = np.full(self._n, values, dtype=dtype)
        self._cols[name] = arr

    def drop(self, names: Iterable[str]) -> Frame:
        gone = set(names)
        return Frame({k: v for k, v in self._cols.items() if k not in gone}, length=self._n)

    # --- rows -----------------------------------------------------------------------------------------
    def copy(self) -> Frame:
        return Frame({k: v.copy() for k, v in self._cols.items()}, length=self._n)

    def take(self, rows: Any) -> Frame:
        """The rows at integer positions (in that order) or where a boolean mask is True."""
        rows = np.asarray(rows)
        if rows.dtype != bool:
            rows = rows.astype(np.intp, copy=False)  # an empty list too
        length = int(rows.sum()) if rows.dtype == bool else len(rows)
        return Frame({k: v[rows] for k, v in self._cols.items()}, length=length)

    def values(self, names: Sequence[str], dtype: Any = np.float64) -> np.ndarray:
        """The named columns as one [N, len(names)] array."""
        if not names:
            return np.zeros((self._n, 0), dtype=dtype)
        return np.stack([np.asarray(self._cols[k], dtype=dtype) for k in names], axis=1)

    @staticmethod
    def concat(frames: Sequence[Frame]) -> Frame:
        """Rows of every frame, in order (the first frame's columns; every frame must have them)."""
        if not frames:
            return Frame()
        names = frames[0].columns
        out = {}
        for k in names:
            parts = [f[k] for f in frames]
            out[k] = (
                np.ma.concatenate(parts)
                if any(isinstance(p, np.ma.MaskedArray) for p in parts)
                else (np.concatenate(parts))
            )
        return Frame(out, length=sum(len(f) for f in frames))

    # --- conversions ----------------------------------------------------------------------------------
    def to_pandas(self) -> Any:
        """This frame as a pandas DataFrame, as pyarrow converts the table it is (pandas and pyarrow's pandas
        conversion imported here, for a user who asks for one): nullable integers as Int64/Int32."""
        import pandas as pd
        import pyarrow as pa

        plain, masked = {}, {}
        for k, v in self._cols.items():
            if isinstance(v, np.ma.MaskedArray):
                masked[k] = pa.array(np.ma.getdata(v), mask=np.ma.getmaskarray(v))
            elif v.dtype == object:
                kinds = {type(x) for x in v.tolist() if x is not None and not (isinstance(x, float) and x != x)}
                typ = pa.binary() if kinds and all(issubclass(t, bytes) for t in kinds) else None
                plain[k] = pa.array(np.where(isnull(v), None, v).tolist(), type=typ or pa.string())
            else:
                plain[k] = pa.array(v)
        df = pa.table(plain).to_pandas() if plain else pd.DataFrame(index=pd.RangeIndex(self._n))
        types = {pa.int32(): pd.Int32Dtype(), pa.int64(): pd.Int64Dtype()}
        for k, arr in masked.items():
            df[k] = arr.to_pandas(types_mapper=types.get)
        return df[self.columns]

    def __repr__(self) -> str:
        return f"Frame({self._n} rows: {', '.join(self._cols)})"


def objects(values: Sequence[Any]) -> np.ndarray:
    """``values`` as a 1-D object array (bytes and strings kept as Python objects, None as None)."""
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


def _is_array_like(values: Any) -> bool:
    return isinstance(values, np.ndarray | list | tuple) or hasattr(values, "__array__")


def isnull(values: Any) -> np.ndarray:
    """Where a column's values are missing: NaN (floats), None or NaN (object), masked (nullable ints)."""
    if isinstance(values, np.ma.MaskedArray):
        return np.ma.getmaskarray(values).copy()
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        return np.isnan(arr)
    if arr.dtype == object:
        return np.fromiter((v is None or (isinstance(v, float) and v != v) for v in arr), bool, len(arr))
    return np.zeros(len(arr), dtype=bool)


def notnull(values: Any) -> np.ndarray:
    return ~isnull(values)


def as_frame(data: Any) -> Frame:
    """A :class:`Frame` of ``data``: a Frame itself, a mapping of columns, or a pandas DataFrame (a user's or a
    test's, taken column by column through its own methods: pandas is not imported here)."""
    if isinstance(data, Frame):
        return data
    if isinstance(data, Mapping):
        return Frame(data)
    if hasattr(data, "dtypes") and hasattr(data, "columns"):  # a pandas DataFrame
        out = {}
        for name in data.columns:
            s = data[name]
            kind = str(s.dtype)
            if kind in ("Int64", "Int32"):
                na = s.isna().to_numpy(dtype=bool)
                values = s.to_numpy(dtype=np.int64 if kind == "Int64" else np.int32, na_value=0)
                out[str(name)] = np.ma.MaskedArray(values, mask=na)
            elif kind in ("boolean", "string") or kind.startswith("Float"):
                out[str(name)] = s.astype(object).where(s.notna(), None).to_numpy(dtype=object)
            else:
                out[str(name)] = s.to_numpy()
        return Frame(out, length=len(data))
    raise TypeError(f"not a table: {type(data).__name__}")


def nullable_ints(values: Any, mask: Any, dtype: Any = np.int64) -> np.ma.MaskedArray:
    """An integer column with missing values where ``mask`` is True."""
    return np.ma.MaskedArray(np.asarray(values, dtype=dtype), mask=np.asarray(mask, dtype=bool).copy())


# --- numpy <-> Arrow, column by column -----------------------------------------------------------------
# pyarrow's own converters (``pa.array`` on a list or an ndarray, ``to_numpy``) import pandas the first time they
# run, where pandas is installed (pyarrow's pandas shim checks for pandas Series and categoricals): 0.25 s of a
# short run's start. These build and read the arrays from their buffers instead (Arrow's columnar layout: a
# validity bitmap, then the values; strings and bytes as int32 offsets into one data buffer).

_NUMPY_OF = {"int32": np.int32, "int64": np.int64, "float64": np.float64, "double": np.float64}


def arrow_array(values: Any, typ: Any, null: np.ndarray | None = None) -> Any:
    """An Arrow array of ``typ`` (int32, int64, float64, bool, string, binary) from numpy ``values``, null where
    ``null`` is True (the values there are not read)."""
    import pyarrow as pa

    n = len(values)
    null_count = 0 if null is None else int(np.count_nonzero(null))
    validity = pa.py_buffer(np.packbits(~null, bitorder="little")) if null_count else None
    if typ in (pa.string(), pa.binary()):
        items = values.tolist() if isinstance(values, np.ndarray) else list(values)
        encode = typ == pa.string()
        parts = [
            b"" if (null_count and null[i]) or v is None else (v.encode() if encode else bytes(v))
            for i, v in enumerate(items)
        ]
        offsets = np.zeros(n + 1, dtype=np.int32)
        if n:
            np.cumsum(np.fromiter(map(len, parts), dtype=np.int64, count=n), out=offsets[1:], dtype=np.int32)
        buffers = [validity, pa.py_buffer(offsets), pa.py_buffer(b"".join(parts))]
    elif typ == pa.bool_():
        bits = np.packbits(np.asarray(values, dtype=bool), bitorder="little")
        buffers = [validity, pa.py_buffer(bits)]
    else:
        data = np.ascontiguousarray(values, dtype=_NUMPY_OF[str(typ)])
        buffers = [validity, pa.py_buffer(data)]
    return pa.Array.from_buffers(typ, n, buffers, null_count=null_count)


def column_numpy(col: Any, masked_ints: bool = False) -> np.ndarray:
    """An Arrow column (array or chunked array) as a writeable numpy array: floats with NaN where null, strings
    and bytes as an object array with None, bools with nulls as objects (True, False, None), integers plain or,
    with nulls (or ``masked_ints``), a masked array."""
    import pyarrow as pa

    typ = col.type
    n = len(col)
    numeric = pa.types.is_integer(typ) or pa.types.is_float32(typ) or pa.types.is_float64(typ)
    if not (numeric or pa.types.is_boolean(typ)):  # strings, bytes and any other type (a user's file): its values
        out = np.empty(n, dtype=object)
        out[:] = col.to_pylist()
        return out
    chunks = col.chunks if isinstance(col, pa.ChunkedArray) else [col]
    is_bool = pa.types.is_boolean(typ)
    if is_bool:
        dtype = np.dtype(bool)
    elif pa.types.is_integer(typ):
        dtype = np.dtype(f"{'u' if pa.types.is_unsigned_integer(typ) else ''}int{typ.bit_width}")
    else:
        dtype = np.dtype(f"float{typ.bit_width}")
    values = np.empty(n, dtype=dtype)
    valid = np.ones(n, dtype=bool)
    at = 0
    for chunk in chunks:
        k, off = len(chunk), chunk.offset
        if k:
            bufs = chunk.buffers()
            if is_bool:
                raw = np.frombuffer(bufs[1], dtype=np.uint8)
                values[at : at + k] = np.unpackbits(raw, count=off + k, bitorder="little")[off:].astype(bool)
            else:
                values[at : at + k] = np.frombuffer(bufs[1], dtype=dtype, count=off + k)[off:]
            if chunk.null_count and bufs[0] is not None:
                raw = np.frombuffer(bufs[0], dtype=np.uint8)
                valid[at : at + k] = np.unpackbits(raw, count=off + k, bitorder="little")[off:].astype(bool)
        at += k
    if valid.all() and not (masked_ints and dtype.kind in "iu"):
        return values
    if dtype.kind == "f":
        values[~valid] = np.nan
        return values
    if dtype.kind in "iu":
        values[~valid] = 0
        return np.ma.MaskedArray(values, mask=~valid)
    out = values.astype(object)
    out[~valid] = None
    return out
