"""What `armpipe train` reads, checked before any training starts.

Training takes minutes, so every input problem must surface before the first epoch, as one line that names
the file and the problem (a DataError), never as a traceback after the models are trained. Accepted inputs
(``--splits``):

- a directory holding ``train.parquet`` (required), ``val.parquet``, ``test.parquet``: what the split stage
  writes (the samples schema; rows other than ``status == accepted`` are ignored);
- a directory holding ``train.csv`` (required), ``val.csv``, ``test.csv`` in the seed's CSV layout: what the
  seed's data collector node writes and what ``armpipe train`` itself writes beside the models;
- one CSV file in that layout (e.g. the collector's ``left_arm_20251116.csv``). Its rows are cut into blocks
  of :data:`CSV_BLOCK_ROWS` consecutive rows, and the blocks are split like trajectories (``split.fractions``,
  ``split.seed``; pipeline.split.trajectories), so neighbouring frames of one motion do not land on both sides
  of a split.

The seed's CSV layout is the collector's header: ``joint_1..joint_6, end_effector_x, end_effector_y,
end_effector_z, end_effector_roll, end_effector_pitch, end_effector_yaw, depth_3D_x, depth_3D_y, depth_3D_z``,
comma-separated (its header row is optional there, so a header-less file of 15 or 12 numeric columns is read in
that order). The collector writes only rows that passed its RMSE gate, so every CSV row counts as accepted
unless the file has a ``status`` column. ``depth_3D_*`` are needed only for ``train.label_source: camera``.

Checks, per file: it exists and reads; the joint and pose columns (and the label source's own) are present and
numeric; the accepted rows have finite joints within the robot's limits (plus :data:`JOINT_LIMIT_MARGIN_RAD`:
joints in degrees fail here) and finite labels; the train split has at least
:data:`MIN_TRAIN_ROWS` accepted rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.geometry.robot import Robot
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, POSE_COLUMNS, SPLITS, read_dataframe
from pipeline.learning.onnx_export import SEED_CSV_COLUMNS
from pipeline.params import Params
from pipeline.split.trajectories import assign_splits, stable_hash63

# Columns each label source needs on top of the joints and the FK pose (which every source uses).
LABEL_COLUMNS: dict[str, tuple[str, ...]] = {"fk": (), "camera": CAMERA_COLUMNS}
# Columns only the seed's CSV layout has: written as empty fields when the input lacks them.
OPTIONAL_SEED_COLUMNS = tuple(c for c in SEED_CSV_COLUMNS if c not in (*JOINT_COLUMNS, *POSE_COLUMNS))
MIN_TRAIN_ROWS = 10


class TooFewTrainingRows(DataError):
    """Fewer accepted train rows than training needs: ``armpipe run`` then publishes the dataset without models
    and says so (as it does with none), ``armpipe train`` fails with this line."""


JOINT_LIMIT_MARGIN_RAD = 0.5
# About a second of the collector's rows: consecutive rows are one motion, kept on one side of a split.
CSV_BLOCK_ROWS = 30
SPLIT_SUFFIXES = (".parquet", ".csv")


@dataclass(frozen=True)
class SplitFile:
    """One split's rows as read from ``path`` (samples-like columns: ``status``, joints, pose, ...)."""

    name: str
    path: Path
    frame: pd.DataFrame


@dataclass(frozen=True)
class TrainingInputs:
    """The splits found at ``source`` (train always; val and test when present), all checked."""

    source: Path
    layout: str  # "parquet" | "csv" (a directory of split files) | "csv file" (one file, split here)
    splits: dict[str, SplitFile]

    def frame(self, name: str) -> pd.DataFrame | None:
        split = self.splits.get(name)
        return split.frame if split is not None else None


# --- reading one file -----------------------------------------------------------------------------------


def _line(frame: pd.DataFrame, i: int) -> str:
    """Where body row ``i`` of a CSV read by _read_seed_csv sits in its file (1-based lines)."""
    return f"line {i + int(frame.attrs.get('first_line', 2))}"


def _read_seed_csv(path: Path) -> pd.DataFrame:
    """A seed-layout CSV as a frame with numeric joint/pose/depth columns and a ``status`` column."""
    try:
        raw = pd.read_csv(path, header=None, dtype=str, keep_default_na=False, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise DataError("empty file (expected the seed's CSV header and rows)", path=path) from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError) as err:
        problem = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DataError(f"not a readable CSV file ({problem})", path=path) from None
    raw = raw.fillna("").astype(str)
    while raw.shape[1] > 1 and (raw.iloc[:, -1].str.strip() == "").all():  # a trailing comma on every line
        raw = raw.iloc[:, :-1]
    raw, first_line = _named_columns(raw, path)
    frame = pd.DataFrame(index=raw.index)
    for column in raw.columns:
        text = raw[column].str.strip()
        if column == "status":
            frame[column] = text
            continue
        if column not in SEED_CSV_COLUMNS:
            continue  # extra columns are not used
        values = pd.to_numeric(text, errors="coerce")
        bad = values.isna() & (text != "") & ~text.str.lower().isin(("nan", "-nan"))
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataError(f"column {column} is not numeric (line {i + first_line}: {text.iloc[i]!r})", path=path)
        frame[column] = values.astype(np.float64)
    if "status" not in frame.columns:
        frame["status"] = "accepted"  # the collector writes only rows that passed its gate
    frame.attrs["first_line"] = first_line
    return frame


def _named_columns(raw: pd.DataFrame, path: Path) -> tuple[pd.DataFrame, int]:
    """The rows under their column names, and the file line of the first row (1-based).

    The collector's header row is optional: a first row of numbers means the seed's columns in its order.
    """
    first = [v.strip() for v in raw.iloc[0]]
    if any(v in JOINT_COLUMNS for v in first):
        body = raw.iloc[1:].reset_index(drop=True)
        body.columns = first
        return body, 2
    try:
        [float(v) for v in first]
    except ValueError:
        expected = ",".join(SEED_CSV_COLUMNS)
        if len(first) == 1 and any(sep in first[0] for sep in (";", "\t", " ")):
            raise DataError(f"not comma-separated (header {first[0][:60]!r}); expected {expected}", path=path) from None
        raise DataError(f"no joint columns (header {','.join(first)[:80]!r}); expected {expected}", path=path) from None
    if len(first) not in (len(SEED_CSV_COLUMNS), len(JOINT_COLUMNS) + len(POSE_COLUMNS)):
        raise DataError(
            f"no header and {len(first)} columns; a header-less file has the seed's 15 (or the first 12)", path=path
        )
    body = raw.reset_index(drop=True)
    body.columns = list(SEED_CSV_COLUMNS[: len(first)])
    return body, 1


def read_split_file(path: str | Path) -> pd.DataFrame:
    """Rows of one split file, Parquet (samples schema) or the seed's CSV, by suffix; unchecked."""
    path = Path(path)
    if not path.is_file():
        raise DataError("split file not found" + (" (it is a directory)" if path.is_dir() else ""), path=path)
    if path.suffix.lower() == ".csv":
        return _read_seed_csv(path)
    try:
        return read_dataframe(path)
    except Exception as err:  # pyarrow raises ArrowInvalid, OSError and others on a damaged file
        problem = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DataError(f"not a readable Parquet file ({problem})", path=path) from None


# --- checks ---------------------------------------------------------------------------------------------


def required_columns(label_source: str) -> tuple[str, ...]:
    return (*JOINT_COLUMNS, *POSE_COLUMNS, *LABEL_COLUMNS.get(label_source, ()), "status")


def _row_name(frame: pd.DataFrame, path: Path, i: int) -> str:
    return _line(frame, i) if path.suffix.lower() == ".csv" else f"row {i}"


def check_split_frame(frame: pd.DataFrame, path: Path, label_source: str, robot: Robot | None = None) -> pd.DataFrame:
    """Raise a DataError naming ``path`` for the first problem that would break training; return the frame.

    Columns present with numeric (joints, labels) or text (status) types; accepted rows with finite joints
    (within the robot's limits, when given) and finite labels.
    """
    missing = [c for c in required_columns(label_source) if c not in frame.columns]
    if missing:
        need = (
            f" (train.label_source {label_source} needs {list(LABEL_COLUMNS[label_source])})"
            if any(c in LABEL_COLUMNS.get(label_source, ()) for c in missing)
            else ""
        )
        raise DataError(f"split file lacks columns {missing}{need}", path=path)
    numeric = [*JOINT_COLUMNS, *POSE_COLUMNS, *LABEL_COLUMNS.get(label_source, ())]
    for column in numeric:
        dtype = frame[column].dtype
        if not pd.api.types.is_numeric_dtype(dtype) or pd.api.types.is_bool_dtype(dtype):
            raise DataError(f"column {column} has type {dtype}, expected a number type", path=path)
    status = frame["status"]
    text_like = pd.api.types.is_string_dtype(status.dtype) or pd.api.types.is_object_dtype(status.dtype)
    if not (text_like or isinstance(status.dtype, pd.CategoricalDtype)):
        raise DataError(f"column status has type {status.dtype}, expected text", path=path)
    accepted = (status == "accepted").fillna(False).to_numpy(dtype=bool)
    positions = np.flatnonzero(accepted)
    for group, columns in (("joints", JOINT_COLUMNS), ("labels", numeric[len(JOINT_COLUMNS) :])):
        values = frame[list(columns)].to_numpy(dtype=np.float64, na_value=np.nan)[accepted]
        bad = ~np.isfinite(values)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise DataError(
                f"{int(bad.any(axis=1).sum())} of {len(values)} accepted rows have non-finite {group} "
                f"(first: {_row_name(frame, path, int(positions[row]))}, {columns[col]})",
                path=path,
            )
    if robot is not None and len(positions):
        q = frame[list(JOINT_COLUMNS)].to_numpy(dtype=np.float64)[accepted]
        lower = np.asarray(robot.lower, dtype=np.float64)
        upper = np.asarray(robot.upper, dtype=np.float64)
        outside = (q < lower - JOINT_LIMIT_MARGIN_RAD) | (q > upper + JOINT_LIMIT_MARGIN_RAD)
        if outside.any():
            row, j = np.argwhere(outside)[0]
            raise DataError(
                f"{int(outside.any(axis=1).sum())} accepted rows have joints outside {robot.name}'s limits "
                f"(first: {_row_name(frame, path, int(positions[row]))}, {JOINT_COLUMNS[j]} = {q[row, j]:.6g} rad, "
                f"limits [{lower[j]:.6g}, {upper[j]:.6g}]); joints must be radians, in the robot file's order",
                path=path,
            )
    return frame


def accepted_count(frame: pd.DataFrame) -> int:
    return int((frame["status"] == "accepted").fillna(False).sum())


# --- finding the splits ---------------------------------------------------------------------------------


def _split_files_in(directory: Path) -> tuple[str, dict[str, Path]]:
    found: dict[str, dict[str, Path]] = {s: {} for s in SPLIT_SUFFIXES}
    for name in SPLITS:
        for suffix in SPLIT_SUFFIXES:
            path = directory / f"{name}{suffix}"
            if path.exists():
                found[suffix][name] = path
    both = sorted(set(found[".parquet"]) & set(found[".csv"]))
    if both:
        raise DataError(
            f"holds both {both[0]}.parquet and {both[0]}.csv; keep one format in a splits directory", path=directory
        )
    if "train" in found[".parquet"]:
        if found[".csv"]:
            extra = sorted(p.name for p in found[".csv"].values())
            raise DataError(f"holds train.parquet and {extra}; keep one format in a splits directory", path=directory)
        return "parquet", found[".parquet"]
    if "train" in found[".csv"]:
        if found[".parquet"]:
            extra = sorted(p.name for p in found[".parquet"].values())
            raise DataError(f"holds train.csv and {extra}; keep one format in a splits directory", path=directory)
        return "csv", found[".csv"]
    raise DataError(
        "no train split: expected train.parquet (run the split stage first) or the seed's train.csv", path=directory
    )


def _split_one_csv(frame: pd.DataFrame, path: Path, params: Params) -> dict[str, pd.DataFrame]:
    """Blocks of CSV_BLOCK_ROWS consecutive rows, split as trajectories by pipeline.split.trajectories."""
    n = len(frame)
    block = np.arange(n) // CSV_BLOCK_ROWS
    keyed = frame.copy()
    keyed["recording"] = path.stem
    keyed["stamp_ns"] = np.arange(n, dtype=np.int64)
    keyed["trajectory_id"] = np.array([stable_hash63("csv block", path.stem, int(b)) for b in block], dtype=np.int64)
    split = np.asarray(assign_splits(keyed, params.split), dtype=object)
    return {name: frame[split == name].reset_index(drop=True) for name in SPLITS}


def load_training_inputs(
    source: str | Path, params: Params, label_source: str, robot: Robot | None = None
) -> TrainingInputs:
    """Find, read and check every split at ``source`` (see the module docstring); raise one DataError."""
    source = Path(source)
    if not source.exists():
        raise DataError("not found (--splits takes a directory of split files or one .csv file)", path=source)
    if source.is_dir():
        layout, paths = _split_files_in(source)
        splits = {
            name: SplitFile(name, path, check_split_frame(read_split_file(path), path, label_source, robot))
            for name, path in paths.items()
        }
    elif source.suffix.lower() == ".csv":
        layout = "csv file"
        whole = check_split_frame(read_split_file(source), source, label_source, robot)
        whole = whole[(whole["status"] == "accepted").fillna(False)].reset_index(drop=True)
        if len(whole) < MIN_TRAIN_ROWS:
            raise TooFewTrainingRows(
                f"{len(whole)} accepted rows; training needs at least {MIN_TRAIN_ROWS}", path=source
            )
        splits = {name: SplitFile(name, source, part) for name, part in _split_one_csv(whole, source, params).items()}
    else:
        raise DataError("--splits takes a directory of split files or one .csv file", path=source)
    if params.dwells.train:
        splits = _with_dwells(splits, source, layout)
    train = splits["train"]
    n_train = accepted_count(train.frame)
    if n_train < MIN_TRAIN_ROWS:
        raise TooFewTrainingRows(
            f"{n_train} accepted rows in the train split; training needs at least {MIN_TRAIN_ROWS}", path=train.path
        )
    return TrainingInputs(source=source, layout=layout, splits=splits)


# --- dwells.train: the dwells' averaged samples in place of their frames -----------------------------------

DWELL_SPLITS = ("train", "val")  # what training fits and stops on; the test split stays frames (evaluation's)


def dwells_path(splits_dir: Path) -> Path:
    """dwells.parquet beside the splits folder (``armpipe run``'s DIR, DVC's data/), else inside it."""
    from pipeline.split.dwells import DWELLS_FILE

    beside, inside = Path(splits_dir).parent / DWELLS_FILE, Path(splits_dir) / DWELLS_FILE
    return inside if inside.is_file() and not beside.is_file() else beside


def _with_dwells(splits: dict[str, SplitFile], source: Path, layout: str) -> dict[str, SplitFile]:
    """The train and val splits with each ok dwell's frames replaced by its one averaged sample (``dwells.train``).

    A dwell's rows are matched by (recording, trajectory_id); its averaged sample takes the split's columns it
    has (joints, FK pose, camera position) and counts as accepted.
    """
    path = dwells_path(source)
    if layout != "parquet":
        raise DataError("dwells.train needs the split stage's Parquet splits, dwells.parquet beside them", path=source)
    if not path.is_file():
        raise DataError("dwells.train is on but there is no dwells.parquet beside the splits (run the split stage)",
                        path=path)  # fmt: skip
    dwells = read_split_file(path)
    missing = [c for c in ("recording", "trajectory_id", "status", "split") if c not in dwells.columns]
    if missing:
        raise DataError(f"not a dwells table: lacks columns {missing}", path=path)
    ok = dwells[(dwells["status"] == "ok").to_numpy(dtype=bool, na_value=False)]
    out = dict(splits)
    for name in DWELL_SPLITS:
        if name not in splits:
            continue
        frame = splits[name].frame
        for column in ("recording", "trajectory_id"):
            if column not in frame.columns:
                raise DataError(f"dwells.train needs the split's {column} column", path=splits[name].path)
        mine = ok[(ok["split"] == name).to_numpy(dtype=bool, na_value=False)]
        keys = set(zip(mine["recording"].astype(str), mine["trajectory_id"].astype("int64"), strict=True))
        tid = frame["trajectory_id"].astype("Int64").fillna(-1).astype("int64")
        pairs = zip(frame["recording"].astype(str), tid, strict=True)
        in_dwell = np.fromiter((k in keys for k in pairs), dtype=bool, count=len(frame))
        averaged = mine[[c for c in frame.columns if c in mine.columns and c not in ("status", "split")]].copy()
        averaged["status"] = "accepted"
        averaged["split"] = name
        merged = pd.concat([frame[~in_dwell], averaged.reindex(columns=frame.columns)], ignore_index=True)
        out[name] = SplitFile(name, splits[name].path, merged)
    return out


def check_output_dir(out_dir: str | Path) -> Path:
    """Create ``out_dir`` now, so that an unusable output path fails before training, not after it."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise DataError("cannot write the models there: it is a file, not a directory", path=out_dir) from None
    except OSError as err:
        raise DataError(f"cannot create the models directory ({err.strerror})", path=out_dir) from None
    return out_dir


# --- the seed's CSV files -------------------------------------------------------------------------------


def seed_csv_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with the seed-only columns it lacks (depth_3D_*) added as empty (NaN -> an empty CSV field)."""
    missing = [c for c in OPTIONAL_SEED_COLUMNS if c not in frame.columns]
    if not missing:
        return frame
    return frame.assign(**{c: np.full(len(frame), np.nan) for c in missing})
