"""Table schemas from schemas/*.yaml: Arrow schemas, validation on write, deterministic Parquet I/O.

The files describe themselves: every field of a written table carries its schema entry in the Arrow field
metadata (``description``; numeric fields also ``unit``, "1" for dimensionless numbers and indices), and
the schema's name and version sit in the table metadata. Nullable columns hold Parquet nulls where a value is
missing (NaN in a float column, None in a string one, a masked entry of a nullable integer column: see
pipeline.io.frame), so ``IS NULL`` finds them and pyarrow's ``null_count`` counts them; :func:`read_parquet` gives
them back as a :class:`~pipeline.io.frame.Frame` of numpy columns (NaN for floats, masked nullable integers), so
armpipe's own NaN arithmetic is unchanged. Nothing here imports pandas but :func:`read_dataframe`, for what asks
for a DataFrame (the files still carry pandas' metadata key, so ``pandas.read_parquet`` reads the nullable
integers as Int64).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import DataError
from pipeline.io.atomic import atomic_path
from pipeline.io.frame import Frame, arrow_array, as_frame, column_numpy, isnull
from pipeline.resources import has_schema, schema_text
from pipeline.yamlfile import load_yaml_text

# Arrow's buffers from the system allocator (unless ARROW_DEFAULT_MEMORY_POOL chooses): pyarrow's default, mimalloc,
# keeps what a read frees as resident pages, so reading a recording's hand-off tables back (the run's cache, DVC's
# stages) left its Arrow copy in the process's peak memory, growing with the recording (120 s: +40 MB, 30 s: +10).
if "ARROW_DEFAULT_MEMORY_POOL" not in os.environ:
    pa.set_memory_pool(pa.system_memory_pool())

_ARROW_TYPES = {
    "string": pa.string(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
    "binary": pa.binary(),
}
STATUSES = (
    "led_not_found",
    "depth_invalid",
    "no_joint_state",
    "x_out_of_range",
    "rmse_above_gate",
    "accepted",
)
SPLITS = ("train", "val", "test")
UNIT_KEY = b"unit"
DESCRIPTION_KEY = b"description"
DIMENSIONLESS = "1"


@dataclass(frozen=True)
class Column:
    name: str
    type: str
    nullable: bool
    unit: str
    doc: str


@dataclass(frozen=True)
class TableSchema:
    name: str
    version: int
    columns: tuple[Column, ...]
    # status -> {kind: doc}: the values status_detail may take per status (schemas with a status_detail column)
    status_details: dict[str, dict[str, str]] = field(default_factory=dict)
    # status -> doc: the values a ``status`` column may take, where the schema declares its own (dwells);
    # empty: the samples' STATUSES
    statuses: dict[str, str] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def arrow(self) -> pa.Schema:
        fields = [
            pa.field(c.name, _ARROW_TYPES[c.type], nullable=c.nullable, metadata=field_metadata(c))
            for c in self.columns
        ]
        meta = {"armpipe.schema": self.name, "armpipe.schema_version": str(self.version)}
        return pa.schema(fields, metadata={**meta, "pandas": self._pandas_metadata()})

    def _pandas_metadata(self) -> str:
        """pandas' own metadata key, naming only the nullable integer columns' dtype (Int64, Int32): a plain
        ``pd.read_parquet`` then reads them as nullable integers instead of float64 (which rounds a nanosecond
        stamp by up to 128 ns). The other columns take pyarrow's default conversion."""
        nullable_ints = [
            {"name": c.name, "field_name": c.name, "pandas_type": c.type, "numpy_type": c.type.capitalize()}
            for c in self.columns
            if c.type.startswith("int") and c.nullable
        ]
        meta = {
            "index_columns": [],
            "column_indexes": [],
            "columns": nullable_ints,
            "pandas_version": _pandas_version(),
        }
        return json.dumps(meta, sort_keys=True)


@cache
def _pandas_version() -> str:
    """The installed pandas' version, as the files' pandas metadata names it, without importing pandas: from the
    name of the first ``pandas-<version>.dist-info`` folder on sys.path (a wheel's install, where pandas is
    imported from), else from importlib.metadata (which imports email, zipfile and csv: 15-20 ms of every
    process's start-up)."""
    import sys

    for entry in sys.path:
        folder = Path(entry or ".")
        if (folder / "pandas").is_dir():
            found = sorted(folder.glob("pandas-*.dist-info"))
            if len(found) == 1:
                return found[0].name[len("pandas-") : -len(".dist-info")]
            break
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pandas")
    except PackageNotFoundError:
        return ""


def is_numeric(type_name: str) -> bool:
    return type_name.startswith(("int", "float"))


def field_metadata(col: Column) -> dict[bytes, bytes]:
    """A column's Arrow field metadata: its description, and its unit when it is numeric."""
    meta = {DESCRIPTION_KEY: col.doc.encode()}
    if is_numeric(col.type):
        meta[UNIT_KEY] = col.unit.encode()
    return meta


@cache
def load_schema(name: str) -> TableSchema:
    # schemas/ of the checkout, or the wheel's copy; libyaml's parser when built (10x faster: 0.1 s per table)
    data = load_yaml_text(schema_text(name))
    cols = tuple(
        Column(**{k: c.get(k, "") for k in ("name", "type", "nullable", "unit", "doc")}) for c in data["columns"]
    )
    details = {str(s): {str(k): str(d) for k, d in ks.items()} for s, ks in data.get("status_details", {}).items()}
    statuses = {str(s): str(d) for s, d in data.get("statuses", {}).items()}
    return TableSchema(
        name=data["name"], version=int(data["version"]), columns=cols, status_details=details, statuses=statuses
    )


def column_group(schema_name: str, pattern: str) -> tuple[str, ...]:
    """The names of a schema's columns that match ``pattern`` (a full-match regex), in schema order."""
    names = tuple(c.name for c in load_schema(schema_name).columns if re.fullmatch(pattern, c.name))
    if not names:
        raise ValueError(f"schema {schema_name!r} has no column matching {pattern!r}")
    return names


# Column groups that stages read and write by name, taken from the schemas (schemas/samples.yaml and the locate
# stage's table) so that the names are declared once.
JOINT_COLUMNS = column_group("samples", r"joint_\d+")  # joint_1..joint_6, rad
POSE_COLUMNS = column_group("samples", r"end_effector_\w+")  # FK pose: x, y, z (m), roll, pitch, yaw (rad)
CAMERA_COLUMNS = column_group("samples", r"depth_3D_[xyz]")  # the camera-measured LED position, world, m
PIXEL_COLUMNS = column_group("samples", r"led_[uv]")  # the LED's pixel position, px
OPTICAL_COLUMNS = column_group("stage_locate", r"led_optical_[xyz]")  # the LED in the optical frame, m
# both of a frame's lights (the detector's choice, its runner-up), kept by locate for the gate's calibrated check
CANDIDATE_COLUMNS = column_group("stage_locate", r"cand_[ab]_\w+")


def to_table(data: Any, schema_name: str, extra_ok: bool = False) -> pa.Table:
    """Validate ``data`` (a :class:`~pipeline.io.frame.Frame`, a mapping of columns or a pandas DataFrame) against
    a schema (all problems at once) and convert it to an Arrow table in schema order."""
    df = as_frame(data)
    schema = load_schema(schema_name)
    problems: list[str] = []
    missing = [n for n in schema.names if n not in df.columns]
    if missing:
        problems.append(f"missing columns {missing}")
    extra = [c for c in df.columns if c not in schema.names]
    if extra and not extra_ok:
        problems.append(f"columns not in schema {extra}")
    if not missing:
        for col in schema.columns:
            if not col.nullable and isnull(df[col.name]).any():
                problems.append(f"column {col.name} has nulls")
        allowed = tuple(schema.statuses) or STATUSES
        if "status" in df.columns:
            status = df["status"]
            known = np.isin(np.asarray(status, dtype=object), np.asarray(allowed, dtype=object))
            if not known.all():
                bad = sorted(set(status[~known].tolist()) - set(allowed), key=str)
                problems.append(f"unknown status values {bad}")
        if "split" in df.columns:
            s = np.asarray(df["split"], dtype=object)
            has = ~isnull(s)
            if not np.isin(s[has], np.asarray(SPLITS, dtype=object)).all():
                problems.append("split must be train, val, test or null")
            per_frame = not schema.statuses  # a frame's split needs its acceptance; a dwell's is its trajectory's
            if per_frame and "status" in df.columns and (has & (np.asarray(df["status"]) != "accepted")).any():
                problems.append("split set on a row that is not accepted")
        if "status_detail" in schema.names and "status" in df.columns:
            problems += _detail_problems(df["status"], df["status_detail"], schema.status_details)
    if problems:
        raise DataError(f"{schema_name} table does not match schemas/{schema_name}.yaml: " + "; ".join(problems))
    arrays = []
    for col in schema.columns:
        values = df[col.name]
        typ = _ARROW_TYPES[col.type]
        if col.type in ("string", "binary"):
            arrays.append(arrow_array(np.asarray(values, dtype=object), typ, isnull(values)))
        elif col.type.startswith("int") and col.nullable:
            null = isnull(values)
            data = np.asarray(np.ma.getdata(values) if isinstance(values, np.ma.MaskedArray) else values)
            if data.dtype.kind == "f":  # a float column of whole numbers with NaN (a user's table)
                data = np.where(null, 0, data)
            arrays.append(arrow_array(data, typ, null))
        elif col.nullable:  # NaN (and None) -> null: a missing value, as the schema declares
            arr = np.asarray(values)
            null = isnull(arr)
            if arr.dtype == object:
                arr = np.where(null, np.nan, arr).astype(np.float64)
            arrays.append(arrow_array(arr, typ, null if col.type == "float64" else None))
        else:
            arrays.append(arrow_array(np.asarray(values), typ))
    return pa.Table.from_arrays(arrays, schema=schema.arrow())


def _detail_problems(status: Any, detail: Any, kinds: dict[str, dict[str, str]]) -> list[str]:
    """status_detail must be null on accepted rows and, where set, one of its status's kinds (armpipe's gate sets
    one on every rejected row; rows made elsewhere, e.g. by hand in a test, may leave it null)."""
    problems = []
    status = np.asarray(status, dtype=object)
    detail = np.asarray(detail, dtype=object)
    accepted = status == "accepted"
    has = ~isnull(detail)
    if (accepted & has).any():
        problems.append("status_detail set on an accepted row")
    pairs = set(zip(status[~accepted & has].tolist(), detail[~accepted & has].tolist(), strict=True))
    bad = sorted(f"{s}/{d}" for s, d in pairs if d not in kinds.get(s, {}))
    if bad:
        problems.append(f"unknown status_detail values {bad}")
    return problems


def write_parquet(df: Any, path: str | Path, schema_name: str) -> Path:
    """Validate and write atomically; same frame in -> same bytes out (no timestamps, fixed writer options)."""
    return write_table(to_table(df, schema_name), path)


def write_table(table: pa.Table, path: str | Path) -> Path:
    """Write a table made by :func:`to_table` (or rows of one) atomically, with write_parquet's options."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", use_dictionary=True, write_statistics=True)
    return Path(path)


def read_parquet(path: str | Path, schema_name: str | None = None, *, leave_out: Sequence[str] = ()) -> Frame:
    """The one read path for armpipe's tables, as a :class:`~pipeline.io.frame.Frame`: nullable integer columns
    come back as masked int64/int32 arrays (a plain ``to_numpy()`` turns an int64 column with nulls into float64,
    which rounds nanosecond stamps), floats with NaN where null, strings and bytes as object arrays with None.

    Columns the schema (named here, or recorded in the file's metadata) declares nullable, and any integer
    column holding nulls, are nullable ints; the rest are plain numpy arrays.

    Read as one file (``ParquetFile``), the same table as ``pq.read_table`` gives for a file, without its dataset
    layer: that imports ``pyarrow.dataset`` (10-15 ms of a short run's start-up) and costs 0.5-2 ms a table more.
    ``leave_out``: columns not read (those the file lacks are ignored).
    """
    with pq.ParquetFile(path) as parquet:
        if leave_out:
            skip = set(leave_out)
            table = parquet.read(columns=[c for c in parquet.schema_arrow.names if c not in skip])
        else:
            table = parquet.read()
    return frame_from_table(table, schema_name)


def frame_from_table(table: pa.Table, schema_name: str | None = None) -> Frame:
    """An Arrow table as a :class:`~pipeline.io.frame.Frame`, nullable ints masked (see :func:`read_parquet`)."""
    name = schema_name or (table.schema.metadata or {}).get(b"armpipe.schema", b"").decode() or None
    nullable: set[str] = set()
    if name and has_schema(name):
        nullable = {c.name for c in load_schema(name).columns if c.type.startswith("int") and c.nullable}
    out = {f.name: column_numpy(table.column(f.name), masked_ints=f.name in nullable) for f in table.schema}
    return Frame(out, length=table.num_rows)


def read_dataframe(path: str | Path, schema_name: str | None = None) -> Any:
    """A Parquet file as a pandas DataFrame, for what asks for one (training reads its split files, which a user
    may have written, so any Arrow type; pandas is imported here): pyarrow's conversion, nullable integer
    columns (the schema's, or any integer column with nulls) as pandas' Int64/Int32, not float64."""
    import pandas as pd

    with pq.ParquetFile(path) as parquet:
        table = parquet.read()
    name = schema_name or (table.schema.metadata or {}).get(b"armpipe.schema", b"").decode() or None
    nullable: set[str] = set()
    if name and has_schema(name):
        nullable = {c.name for c in load_schema(name).columns if c.type.startswith("int") and c.nullable}
    for f in table.schema:
        if pa.types.is_integer(f.type) and table.column(f.name).null_count:
            nullable.add(f.name)
    plain = table.drop_columns([c for c in nullable if c in table.column_names])
    df = plain.to_pandas()
    types = {pa.int32(): pd.Int32Dtype(), pa.int64(): pd.Int64Dtype()}
    for col in nullable:
        if col in table.column_names:
            df[col] = table.column(col).to_pandas(types_mapper=types.get)
    return df[table.column_names]


def empty_frame(schema_name: str) -> Frame:
    return frame_from_table(load_schema(schema_name).arrow().empty_table(), schema_name)


def markdown_table(schema_name: str) -> str:
    """The schema as a Markdown table (docs/outputs.md's column reference is this text; a test keeps them equal)."""
    schema = load_schema(schema_name)
    lines = ["| column | type | unit | meaning |", "|---|---|---|---|"]
    for c in schema.columns:
        null = "" if not c.nullable else ", nullable"
        doc = c.doc.replace("|", "\\|")  # a literal bar inside a cell
        lines.append(f"| `{c.name}` | {c.type}{null} | {c.unit} | {doc} |")
    return "\n".join(lines)


def markdown_statuses(schema_name: str) -> str:
    """The schema's own ``status`` values as a Markdown table."""
    lines = ["| status | meaning |", "|---|---|"]
    lines += [f"| `{status}` | {doc} |" for status, doc in load_schema(schema_name).statuses.items()]
    return "\n".join(lines)


def markdown_status_details(schema_name: str) -> str:
    """The schema's status_detail kinds as a Markdown table."""
    lines = ["| status | status_detail | meaning |", "|---|---|---|"]
    for status, kinds in load_schema(schema_name).status_details.items():
        lines += [f"| `{status}` | `{kind}` | {doc} |" for kind, doc in kinds.items()]
    return "\n".join(lines)


if __name__ == "__main__":  # python -m pipeline.io.tables samples  -> print the Markdown table
    import sys

    print(markdown_table(sys.argv[1] if len(sys.argv) > 1 else "samples"))
