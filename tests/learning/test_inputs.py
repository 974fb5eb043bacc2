"""pipeline.learning.inputs: the training inputs (Parquet splits, the seed's CSV files, one collector CSV) are
read as given and checked before any training: a bad input is one line naming its file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from quick_training import quick_params

from pipeline.errors import DataError
from pipeline.learning.onnx_export import SEED_CSV_COLUMNS
from pipeline.learning.synth import synth_dataset
from pipeline.learning.train import train_models

ROOT = Path(__file__).resolve().parents[2]
SEED_HEADER = (
    "joint_1,joint_2,joint_3,joint_4,joint_5,joint_6,end_effector_x,end_effector_y,end_effector_z,"
    "end_effector_roll,end_effector_pitch,end_effector_yaw,depth_3D_x,depth_3D_y,depth_3D_z"
)  # the collector node's csv_headers, in its order (../shared/seed, DataCollector::CsvFileWriteStart)


def _seed_csv_text(frame: pd.DataFrame, header: bool = True) -> str:
    body = frame[SEED_HEADER.split(",")].to_csv(index=False, header=False, float_format="%.9g")
    return (SEED_HEADER + "\n" if header else "") + body


@pytest.fixture(scope="module")
def rows(robot) -> pd.DataFrame:
    return synth_dataset(robot, 400, np.random.default_rng(5))


@pytest.fixture()
def no_training(monkeypatch):
    """Fail the test if training starts: input problems must surface before it."""

    def refuse(*args, **kwargs):
        raise AssertionError("training started before the inputs were found bad")

    monkeypatch.setattr("pipeline.learning.train.train_fk", refuse)


def test_splits_without_depth_columns_train_and_write_the_seeds_csv_with_them_empty(rows, tmp_path):
    splits = tmp_path / "splits"
    splits.mkdir()
    keep = ["status", *SEED_CSV_COLUMNS[:12]]  # a lab's own table: joints, FK pose, no camera columns
    for name, part in (("train", rows[:300]), ("val", rows[300:350]), ("test", rows[350:])):
        part[keep].to_parquet(splits / f"{name}.parquet")
    train_models(splits, quick_params(), tmp_path / "m", device="cpu")
    for name, n in (("train", 300), ("val", 50), ("test", 50)):
        text = (tmp_path / "m" / f"{name}.csv").read_text()
        lines = text.splitlines()
        assert lines[0] == SEED_HEADER and len(lines) == n + 1
        assert all(line.endswith(",,,") for line in lines[1:])  # depth_3D_x/y/z written as empty fields
        back = pd.read_csv(tmp_path / "m" / f"{name}.csv")
        assert back[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].isna().all().all()
        np.testing.assert_allclose(
            back["joint_3"], rows[keep]["joint_3"].iloc[{"train": 0, "val": 300, "test": 350}[name] :][:n], rtol=1e-8
        )


def test_the_seeds_csv_files_are_training_input(rows, tmp_path):
    splits = tmp_path / "csv"
    splits.mkdir()
    (splits / "train.csv").write_text(_seed_csv_text(rows[:300]))
    (splits / "val.csv").write_text(_seed_csv_text(rows[300:], header=False))  # the header is optional there
    summary = train_models(splits, quick_params(), tmp_path / "m", device="cpu")
    assert summary["fk"]["data"]["train_rows"] == 300 and summary["fk"]["data"]["val_rows"] == 100
    assert set(summary["fk"]["data"]["split_files"]) == {"train", "val"}
    assert (tmp_path / "m" / "train.csv").read_text().splitlines()[0] == SEED_HEADER
    # the models' own CSV output reads back as input (its depth fields empty or not)
    again = train_models(tmp_path / "m", quick_params(), tmp_path / "m2", device="cpu")
    assert again["fk"]["data"]["train_hash"] == summary["fk"]["data"]["train_hash"]


def test_one_collector_csv_is_split_in_blocks_of_consecutive_rows(robot, tmp_path):
    from pipeline.learning.inputs import CSV_BLOCK_ROWS, load_training_inputs, read_split_file

    frame = synth_dataset(robot, 1500, np.random.default_rng(6))
    path = tmp_path / "left_arm_20251116.csv"
    path.write_text(_seed_csv_text(frame))
    params = quick_params()
    inputs = load_training_inputs(path, params, "fk", robot)
    assert inputs.layout == "csv file" and set(inputs.splits) == {"train", "val", "test"}
    row_of = {v: i for i, v in enumerate(read_split_file(path)["joint_1"])}
    block_split = {}
    for name, split in inputs.splits.items():
        for v in split.frame["joint_1"]:
            block = row_of[v] // CSV_BLOCK_ROWS
            assert block_split.setdefault(block, name) == name  # a block never straddles two splits
    counts = {name: len(s.frame) for name, s in inputs.splits.items()}
    assert sum(counts.values()) == 1500
    assert abs(counts["train"] / 1500 - 0.8) < 0.05 and abs(counts["val"] / 1500 - 0.1) < 0.05
    assert load_training_inputs(path, params, "fk", robot).splits["val"].frame.equals(inputs.splits["val"].frame)
    summary = train_models(path, params, tmp_path / "m", device="cpu")
    assert summary["fk"]["data"]["train_rows"] == counts["train"]
    assert len(pd.read_csv(tmp_path / "m" / "test.csv")) == counts["test"]


def _write(path: Path, frame: pd.DataFrame) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".csv":
        path.write_text(_seed_csv_text(frame))
    else:
        frame.to_parquet(path)
    return path


def _bad_inputs(rows: pd.DataFrame, tmp: Path) -> dict[str, tuple[Path, str, dict]]:
    """name -> (the --splits argument, the message expected (regex), train params)."""
    cases: dict[str, tuple[Path, str, dict]] = {}
    d = tmp / "no_joint"
    _write(d / "train.parquet", rows.drop(columns=["joint_3"]))
    cases["missing column"] = (d, r"train\.parquet: split file lacks columns \['joint_3'\]", {})
    d = tmp / "text_joint"
    _write(d / "train.parquet", rows.assign(joint_2=rows["joint_2"].astype(str)))
    cases["text column"] = (d, r"train\.parquet: column joint_2 has type .*, expected a number type", {})
    d = tmp / "nan_joint"
    _write(d / "train.parquet", rows.assign(joint_4=np.where(np.arange(len(rows)) == 5, np.nan, rows["joint_4"])))
    cases["nan joint"] = (
        d,
        r"train\.parquet: 1 of 400 accepted rows have non-finite joints \(first: row 5, joint_4\)",
        {},
    )
    d = tmp / "degrees"
    _write(d / "train.csv", rows.assign(joint_2=np.degrees(rows["joint_2"])))
    cases["degrees"] = (
        d,
        r"train\.csv: \d+ accepted rows have joints outside left_arm's limits \(first: line \d+, joint_2",
        {},
    )
    d = tmp / "few"
    _write(d / "train.parquet", rows[:9])
    cases["too few rows"] = (d, r"train\.parquet: 9 accepted rows in the train split; training needs at least 10", {})
    d = tmp / "camera"
    _write(d / "train.parquet", rows.drop(columns=["depth_3D_x", "depth_3D_y", "depth_3D_z"]))
    cases["camera without depth"] = (
        d,
        r"lacks columns \['depth_3D_x', 'depth_3D_y', 'depth_3D_z'\] \(train\.label_source camera",
        {"label_source": "camera"},
    )
    d = tmp / "mixed"
    _write(d / "train.parquet", rows)
    _write(d / "val.csv", rows)
    cases["two formats"] = (d, r"mixed: holds train\.parquet and \['val\.csv'\]; keep one format", {})
    d = tmp / "val_broken"
    _write(d / "train.parquet", rows)
    (d / "val.parquet").write_bytes(b"PAR1 not really")
    cases["unreadable val"] = (d, r"val\.parquet: not a readable Parquet file", {})
    d = tmp / "words"
    _write(d / "train.csv", rows)
    lines = (d / "train.csv").read_text().splitlines()
    lines[3] = "abc" + lines[3][lines[3].index(",") :]
    (d / "train.csv").write_text("\n".join(lines) + "\n")
    cases["word in csv"] = (d, r"train\.csv: column joint_1 is not numeric \(line 4: 'abc'\)", {})
    semi = tmp / "semicolons.csv"
    semi.write_text(_seed_csv_text(rows).replace(",", ";"))
    cases["semicolons"] = (semi, r"semicolons\.csv: not comma-separated", {})
    empty = tmp / "empty.csv"
    empty.write_text("")
    cases["empty csv"] = (empty, r"empty\.csv: empty file", {})
    cases["nothing there"] = (tmp / "nowhere", r"nowhere: not found", {})
    d = tmp / "no_train"
    _write(d / "val.parquet", rows)
    cases["no train split"] = (d, r"no_train: no train split: expected train\.parquet", {})
    return cases


BAD_INPUTS = [
    "missing column",
    "text column",
    "nan joint",
    "degrees",
    "too few rows",
    "camera without depth",
    "two formats",
    "unreadable val",
    "word in csv",
    "semicolons",
    "empty csv",
    "nothing there",
    "no train split",
]


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_inputs_are_one_line_errors_naming_the_file_before_any_training(case, rows, tmp_path, no_training):
    source, message, train = _bad_inputs(rows, tmp_path)[case]
    with pytest.raises(DataError, match=message) as err:
        train_models(source, quick_params(**train), tmp_path / "out", device="cpu")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out" / "fk.onnx").exists()
