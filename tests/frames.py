"""The tests read armpipe's tables as pandas DataFrames: :func:`pandas_of` converts what the pipeline hands over
(a :class:`pipeline.io.frame.Frame`, or a stage's result record holding Frames) at this edge, so the assertions
stay pandas' own. pandas is the tests' tool, not the pipeline's (tests/run/test_no_pandas.py)."""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline.io.frame import Frame

# the fields of the stages' records that hold tables
_TABLE_FIELDS = ("samples", "table", "frames", "deprojected", "led_candidates")


def pandas_of(obj: Any) -> Any:
    """``obj`` with every Frame in it as a DataFrame: a Frame, a result record (a copy), a tuple or list of them."""
    if isinstance(obj, Frame):
        return obj.to_pandas()
    if isinstance(obj, tuple | list):
        return type(obj)(pandas_of(o) for o in obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        changes = {
            f.name: getattr(obj, f.name).to_pandas()
            for f in dataclasses.fields(obj)
            if f.name in _TABLE_FIELDS and isinstance(getattr(obj, f.name), Frame)
        }
        return dataclasses.replace(obj, **changes) if changes else obj
    return obj


def read_parquet(path: Any, schema_name: str | None = None) -> Any:
    """pipeline.io.tables.read_parquet's table as a DataFrame (nullable ints as Int64, as pandas reads them)."""
    from pipeline.io.tables import read_parquet as read

    return read(path, schema_name).to_pandas()


def read_table(path: Any, schema_name: str | None = None) -> Any:
    """pipeline.io.store.read_table's table as a DataFrame."""
    from pipeline.io.store import read_table as read

    return read(path, schema_name).to_pandas()
