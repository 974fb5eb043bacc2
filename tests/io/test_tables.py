"""pipeline.io.tables: the Parquet files armpipe writes describe themselves. Read with pyarrow alone (no armpipe),
every column has its description and, when numeric, its unit; missing values are nulls, never NaN; and
``status_detail`` names the kind of each rejection, as the simulator's truth says it should be."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import yaml
from armpipe_process import REPO, run_armpipe

JOINTS = [f"joint_{i}" for i in range(1, 7)]
# The CONTRACT's units, written out here (not read from schemas/): what a colleague expects the file to say.
CONTRACT_UNITS = {
    "stamp_ns": "ns",
    **{j: "rad" for j in JOINTS},
    **{f"end_effector_{a}": "m" for a in "xyz"},
    **{f"end_effector_{a}": "rad" for a in ("roll", "pitch", "yaw")},
    "led_u": "px",
    "led_v": "px",
    **{f"depth_3D_{a}": "m" for a in "xyz"},
    "rmse": "m",
}
KNOWN_UNITS = {"ns", "s", "m", "rad", "px", "1"}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s simulated session (LED hidden, depth dropped and holed, joint gaps), run end to end, no training."""
    work = tmp_path_factory.mktemp("tables")
    res = run_armpipe("simulate", "X.mcap", "--duration", 4, "--width", 320, "--height", 240, cwd=work)
    assert res.returncode == 0, res.stderr
    res = run_armpipe("run", "X.mcap", "--params", REPO / "params.yaml", "--out", "RUN", "--skip-train", cwd=work)
    assert res.returncode == 0, res.stderr
    return work


def _files(run: Path) -> dict[str, tuple[Path, str]]:
    out = {"samples": (run / "RUN" / "samples.parquet", "samples"), "truth": (run / "X.truth.parquet", "truth")}
    out.update({s: (run / "RUN" / "splits" / f"{s}.parquet", "samples") for s in ("train", "val", "test")})
    out["dwells"] = (run / "RUN" / "dwells.parquet", "dwells")
    return out


def _schema_yaml(name: str) -> dict:
    return yaml.safe_load((REPO / "schemas" / f"{name}.yaml").read_text(encoding="utf-8"))


def test_every_table_a_run_writes_names_each_columns_unit_and_meaning_in_the_file(run):
    for label, (path, schema_name) in _files(run).items():
        schema = pq.read_schema(path)
        declared = {c["name"]: c for c in _schema_yaml(schema_name)["columns"]}
        assert schema.names == list(declared), label
        assert schema.metadata[b"armpipe.schema"].decode() == schema_name
        for f in schema:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            assert meta["description"] == declared[f.name]["doc"] and meta["description"], (label, f.name)
            if pa.types.is_integer(f.type) or pa.types.is_floating(f.type):
                assert meta["unit"] == declared[f.name]["unit"] and meta["unit"] in KNOWN_UNITS, (label, f.name)
            else:
                assert "unit" not in meta, (label, f.name)  # strings and flags have none
        for col, unit in CONTRACT_UNITS.items():
            if col in schema.names:
                assert schema.field(col).metadata[b"unit"].decode() == unit, (label, col)
    # unitless numbers say so
    samples = pq.read_schema(_files(run)["samples"][0])
    for col in ("frame_index", "led_confidence", "depth_valid_fraction", "trajectory_id"):
        assert samples.field(col).metadata[b"unit"] == b"1"


def test_missing_values_are_nulls_never_nan_and_a_frame_without_joints_has_null_joints(run):
    for label, (path, schema_name) in _files(run).items():
        table = pq.read_table(path)
        nullable = {c["name"]: c["nullable"] for c in _schema_yaml(schema_name)["columns"]}
        for f in table.schema:
            col = table.column(f.name)
            if pa.types.is_floating(f.type):
                assert pc.sum(pc.is_nan(col)).as_py() in (0, None), (label, f.name)  # None: all null
            if not nullable[f.name]:
                assert col.null_count == 0, (label, f.name)
    table = pq.read_table(_files(run)["samples"][0])
    status = table.column("status")
    no_joints = pc.equal(status, "no_joint_state")
    assert pc.sum(no_joints).as_py() >= 5  # the session has joint gaps
    for col in [*JOINTS, "end_effector_x", "end_effector_yaw"]:
        assert pc.all(pc.is_null(table.filter(no_joints).column(col))).as_py(), col
    hidden = table.filter(pc.equal(status, "led_not_found"))
    assert hidden.num_rows >= 5 and hidden.column("led_u").null_count == hidden.num_rows
    # a frame has null joints exactly where the truth's joint gap exceeds sync.max_joint_gap_s (0.1 s)
    truth = pq.read_table(run / "X.truth.parquet", columns=["stamp_ns", "joint_gap_s"]).to_pydict()
    gap_of = dict(zip(truth["stamp_ns"], truth["joint_gap_s"], strict=True))
    stamps = table.column("stamp_ns").to_pylist()
    joint_null = pc.is_null(table.column("joint_1")).to_pylist()
    assert joint_null == [gap_of[s] > 0.1 for s in stamps]
    accepted = table.filter(pc.equal(status, "accepted"))
    assert accepted.column("status_detail").null_count == accepted.num_rows
    assert table.column("status_detail").null_count == accepted.num_rows


def test_plain_pandas_reads_nullable_stamps_as_integers_without_rounding(run):
    path = _files(run)["samples"][0]
    df = pd.read_parquet(path)  # no armpipe, no dtype_backend
    assert df["depth_stamp_ns"].dtype == "Int64" and df["trajectory_id"].dtype == "Int64"
    exact = pq.read_table(path, columns=["depth_stamp_ns"]).column(0).to_pylist()
    assert [None if pd.isna(v) else int(v) for v in df["depth_stamp_ns"]] == exact
    assert df["depth_stamp_ns"].isna().sum() >= 1  # a dropped depth frame
    assert df["joint_1"].dtype == np.float64 and df["joint_1"].isna().sum() >= 5  # null floats read as NaN


def test_status_detail_names_the_kind_the_truth_recorded(run):
    samples = pd.read_parquet(_files(run)["samples"][0])
    truth = pd.read_parquet(run / "X.truth.parquet")
    m = samples.merge(truth, on="stamp_ns", suffixes=("", "_true"), validate="one_to_one")
    want = {
        ("depth_invalid", "depth_dropped"): "no_depth_frame",
        ("depth_invalid", "depth_hole"): "too_few_valid_pixels",
        ("led_not_found", "led_hidden"): "not_detected",
        ("no_joint_state", "joint_gap"): "joint_gap",
    }
    seen = set()
    for (status, event), detail in want.items():
        rows = m[(m["status"] == status) & (m["event"] == event)]
        assert (rows["status_detail"] == detail).all(), (status, event)
        seen |= {(status, event)} if len(rows) else set()
    assert seen == set(want)  # every kind occurs in this session
    no_frame = m["status_detail"] == "no_depth_frame"
    assert m.loc[no_frame, "depth_stamp_ns"].isna().all()
    assert m.loc[m["status_detail"] == "too_few_valid_pixels", "depth_valid_fraction"].lt(0.3).all()


def test_rmse_is_metres_in_the_file_and_millimetres_where_the_summary_names_mm(run):
    samples = pd.read_parquet(_files(run)["samples"][0])
    summary = json.loads((run / "RUN" / "qa" / "summary.json").read_text())["recordings"]["X"]
    rmse = samples["rmse"].dropna().to_numpy()
    assert summary["rmse_mm"]["median"] == pytest.approx(1000.0 * np.median(rmse), rel=1e-12)


def test_status_detail_kinds_from_the_evidence():
    from pipeline.gate.checks import status_detail

    status = np.array(
        ["led_not_found", "led_not_found", "led_not_found", "depth_invalid", "depth_invalid", "depth_invalid",
         "no_joint_state", "no_joint_state", "x_out_of_range", "rmse_above_gate", "rmse_above_gate",
         "rmse_above_gate", "accepted"],
        dtype=object,
    )  # fmt: skip
    detail = status_detail(
        status,
        led_detected=np.array([False, True, True, True, True, True, True, True, True, True, True, True, True]),
        depth_paired=np.array([True, True, True, False, True, True, True, True, True, True, True, True, True]),
        depth_valid_fraction=np.array([np.nan] * 5 + [0.1, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9]),
        joint_gap_s=np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.nan, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]),
        rmse=np.array([np.nan] * 9 + [0.05, np.nan, 0.001, 0.01]),
        off_neighbours=np.array([False] * 11 + [True, False]),
        second_light=np.array([False, True] + [False] * 11),
    )
    assert detail.tolist() == [
        "not_detected",
        "second_light",
        "static_false_led",
        "no_depth_frame",
        "no_depth_window",
        "too_few_valid_pixels",
        "outside_joint_samples",
        "joint_gap",
        "x_above_range",
        "above_allow_rmse",
        "no_camera_position",
        "off_neighbours",
        None,
    ]
    kinds = {k for ks in _schema_yaml("samples")["status_details"].values() for k in ks}
    assert set(detail.tolist()) - {None} == kinds  # every kind the schema lists, and no other


def test_a_write_refuses_a_detail_that_does_not_fit_its_status(tmp_path):
    from pipeline.errors import DataError
    from pipeline.io.tables import empty_frame, write_parquet
    from pipeline.learning.synth import synth_dataset
    from pipeline.params import load_params

    rows = synth_dataset(load_params(REPO / "params.yaml").load_robot(), 3, np.random.default_rng(0))
    assert list(rows.columns) == list(empty_frame("samples").columns)
    rows.loc[0, "status"] = "depth_invalid"
    rows.loc[0, "status_detail"] = "joint_gap"
    rows.loc[1, "status"] = "no_joint_state"  # no detail: allowed (rows made by hand)
    rows.loc[2, "status_detail"] = "no_depth_frame"
    want = r"status_detail set on an accepted row; unknown status_detail values \['depth_invalid/joint_gap'\]"
    with pytest.raises(DataError, match=want):
        write_parquet(rows, tmp_path / "s.parquet", "samples")
    assert not (tmp_path / "s.parquet").exists()


def test_column_groups_are_the_schemas_own_names_in_schema_order():
    """The column groups stages read by name come from the schemas: the CONTRACT's names, in column order."""
    from pipeline.io.tables import (
        CAMERA_COLUMNS,
        JOINT_COLUMNS,
        OPTICAL_COLUMNS,
        PIXEL_COLUMNS,
        POSE_COLUMNS,
        column_group,
    )

    assert tuple(JOINTS) == JOINT_COLUMNS
    assert tuple(f"end_effector_{a}" for a in ("x", "y", "z", "roll", "pitch", "yaw")) == POSE_COLUMNS
    assert CAMERA_COLUMNS == ("depth_3D_x", "depth_3D_y", "depth_3D_z")
    assert PIXEL_COLUMNS == ("led_u", "led_v")
    assert OPTICAL_COLUMNS == ("led_optical_x", "led_optical_y", "led_optical_z")
    assert column_group("stage_joints", r"joint_\d+") == JOINT_COLUMNS
    with pytest.raises(ValueError, match=r"schema 'samples' has no column matching 'nope_\.\*'"):
        column_group("samples", "nope_.*")


def test_the_pandas_version_the_files_name_is_the_installed_one_read_without_importlib_metadata():
    """Parquet's pandas metadata names the installed pandas; found from its dist-info folder (importlib.metadata
    is 15-20 ms of every process's start-up, and stays out of it)."""
    import subprocess
    import sys
    from importlib.metadata import version

    from pipeline.io.tables import _pandas_version

    assert _pandas_version() == version("pandas")
    code = "import sys, pipeline.io.tables as t; t._pandas_version(); print('importlib.metadata' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "False\n"
