"""Table schemas from schemas/*.yaml: Arrow schemas, validation on write, deterministic Parquet I/O."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import DataError
from pipeline.io.atomic import atomic_path
from pipeline.resources import has_schema, schema_text
from pipeline.yamlfile import load_yaml_text

_ARROW_TYPES = {
    "string": pa.string(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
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
# Column groups of schemas/samples.yaml that stages read and write by name (a test checks the schema has them).
JOINT_COLUMNS = tuple(f"joint_{i}" for i in range(1, 7))
CAMERA_COLUMNS = ("depth_3D_x", "depth_3D_y", "depth_3D_z")
OPTICAL_COLUMNS = ("led_optical_x", "led_optical_y", "led_optical_z")  # the locate stage's table, not samples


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

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def arrow(self) -> pa.Schema:
        fields = [pa.field(c.name, _ARROW_TYPES[c.type], nullable=c.nullable) for c in self.columns]
        return pa.schema(fields, metadata={"armpipe.schema": self.name, "armpipe.schema_version": str(self.version)})


@cache
def load_schema(name: str) -> TableSchema:
    # schemas/ of the checkout, or the wheel's copy; libyaml's parser when built (10x faster: 0.1 s per table)
    data = load_yaml_text(schema_text(name))
    cols = tuple(
        Column(**{k: c.get(k, "") for k in ("name", "type", "nullable", "unit", "doc")}) for c in data["columns"]
    )
    return TableSchema(name=data["name"], version=int(data["version"]), columns=cols)


def to_table(df: pd.DataFrame, schema_name: str, extra_ok: bool = False) -> pa.Table:
    """Validate ``df`` against a schema (all problems at once) and convert it to an Arrow table in schema order."""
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
            if not col.nullable and df[col.name].isna().any():
                problems.append(f"column {col.name} has nulls")
        if "status" in df.columns and not df["status"].isin(STATUSES).all():
            bad = sorted(set(df["status"]) - set(STATUSES))
            problems.append(f"unknown status values {bad}")
        if "split" in df.columns:
            s = df["split"]
            if not s.dropna().isin(SPLITS).all():
                problems.append("split must be train, val, test or null")
            if "status" in df.columns and (s.notna() & (df["status"] != "accepted")).any():
                problems.append("split set on a row that is not accepted")
    if problems:
        raise DataError(f"{schema_name} table does not match schemas/{schema_name}.yaml: " + "; ".join(problems))
    arrays = []
    for col in schema.columns:
        values = df[col.name]
        typ = _ARROW_TYPES[col.type]
        if col.type == "string":
            arrays.append(pa.array(values.astype(object).where(values.notna(), None).tolist(), type=typ))
        elif col.type.startswith("int") and col.nullable:
            arrays.append(pa.array(values.astype("Int64"), type=typ))
        else:
            arrays.append(pa.array(values.to_numpy(), type=typ))
    return pa.Table.from_arrays(arrays, schema=schema.arrow())


def write_parquet(df: pd.DataFrame, path: str | Path, schema_name: str) -> Path:
    """Validate and write atomically; same frame in -> same bytes out (no timestamps, fixed writer options)."""
    return write_table(to_table(df, schema_name), path)


def write_table(table: pa.Table, path: str | Path) -> Path:
    """Write a table made by :func:`to_table` (or rows of one) atomically, with write_parquet's options."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", use_dictionary=True, write_statistics=True)
    return Path(path)


_NULLABLE_INTS = {pa.int32(): pd.Int32Dtype(), pa.int64(): pd.Int64Dtype()}


def read_parquet(path: str | Path, schema_name: str | None = None) -> pd.DataFrame:
    """The one read path for armpipe's tables: nullable integer columns come back as pandas' Int64/Int32
    (a plain ``to_pandas()`` turns an int64 column with nulls into float64, which rounds nanosecond stamps).

    Columns the schema (named here, or recorded in the file's metadata) declares nullable, and any integer
    column holding nulls, are nullable ints; the rest keep numpy dtypes.
    """
    return frame_from_table(pq.read_table(path), schema_name)


def frame_from_table(table: pa.Table, schema_name: str | None = None) -> pd.DataFrame:
    """An Arrow table as a DataFrame, nullable ints as pandas' Int64/Int32 (see :func:`read_parquet`)."""
    name = schema_name or (table.schema.metadata or {}).get(b"armpipe.schema", b"").decode() or None
    nullable: set[str] = set()
    if name and has_schema(name):
        nullable = {c.name for c in load_schema(name).columns if c.type.startswith("int") and c.nullable}
    for f in table.schema:
        if pa.types.is_integer(f.type) and table.column(f.name).null_count:
            nullable.add(f.name)
    plain = table.drop_columns([c for c in nullable if c in table.column_names])
    df = plain.to_pandas()
    for col in nullable:
        if col in table.column_names:
            df[col] = table.column(col).to_pandas(types_mapper=_NULLABLE_INTS.get)
    return df[table.column_names]


def empty_frame(schema_name: str) -> pd.DataFrame:
    return load_schema(schema_name).arrow().empty_table().to_pandas()


def markdown_table(schema_name: str) -> str:
    """The schema as a Markdown table (README's column reference is this text; a test keeps them equal)."""
    schema = load_schema(schema_name)
    lines = ["| column | type | unit | meaning |", "|---|---|---|---|"]
    for c in schema.columns:
        null = "" if not c.nullable else ", nullable"
        lines.append(f"| `{c.name}` | {c.type}{null} | {c.unit} | {c.doc} |")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m pipeline.io.tables samples  -> print the Markdown table
    import sys

    print(markdown_table(sys.argv[1] if len(sys.argv) > 1 else "samples"))
