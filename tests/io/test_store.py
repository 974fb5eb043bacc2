"""pipeline.io.store: the DVC stages' hand-offs on disk read back as what the stage made, and the folder index
tells usable, failed and half-written recordings apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import yaml
from armpipe_process import REPO, run_armpipe
from frames import pandas_of

from pipeline.errors import DataError
from pipeline.io import store
from pipeline.records import CameraModel

KNOWN_UNITS = {"ns", "s", "m", "rad", "px", "1"}


@pytest.fixture(scope="module")
def recording_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s simulated session (LED hidden, depth dropped and holed, joint gaps) as X.mcap."""
    work = tmp_path_factory.mktemp("store")
    res = run_armpipe("simulate", "X.mcap", "--duration", 4, "--width", 320, "--height", 240, cwd=work)
    assert res.returncode == 0, res.stderr
    return work


def _schema_yaml(name: str) -> dict:
    return yaml.safe_load((REPO / "schemas" / f"{name}.yaml").read_text(encoding="utf-8"))


def test_the_dvc_stages_hand_off_tables_carry_units_and_nulls_and_read_back_unchanged(recording_dir, tmp_path):
    from pipeline.io import store
    from pipeline.params import load_params
    from pipeline.stages.ingest import ingest_stage
    from pipeline.stages.locate import locate_stage
    from pipeline.stages.sync import sync_stage

    p = load_params(REPO / "params.yaml")
    ing = ingest_stage(recording_dir / "X.mcap", p, p.load_robot())
    synced = sync_stage(ing, p.sync)
    located = locate_stage(ing, p.depth, p.camera, detect=p.detect)
    folder = store.write_ingest(ing, tmp_path / "ingest" / "X")  # one folder per recording
    store.write_sync(synced, tmp_path / "sync" / "X")
    store.write_locate(located, tmp_path / "locate" / "X")
    files = {
        "stage_frames": folder / "frames.parquet",
        "stage_joints": folder / "joints.parquet",
        "stage_deprojected": folder / "deprojected.parquet",
        "stage_depth_stamps": folder / "depth_stamps.parquet",
        "stage_sync": tmp_path / "sync" / "X" / store.TABLE,
        "stage_locate": tmp_path / "locate" / "X" / store.TABLE,
    }
    for name, path in files.items():
        table = pq.read_table(path)
        declared = {c["name"]: c for c in _schema_yaml(name)["columns"]}
        assert table.schema.names == list(declared), name
        for f in table.schema:
            meta = {k.decode(): v.decode() for k, v in f.metadata.items()}
            assert meta["description"] == declared[f.name]["doc"], (name, f.name)
            if pa.types.is_integer(f.type) or pa.types.is_floating(f.type):
                assert meta["unit"] == declared[f.name]["unit"] and meta["unit"] in KNOWN_UNITS, (name, f.name)
            if pa.types.is_floating(f.type):
                assert pc.sum(pc.is_nan(table.column(f.name))).as_py() in (0, None), (name, f.name)
    no_joints = ~np.asarray(synced.table["joints_ok"], bool)
    assert no_joints.sum() >= 5
    sync_file = pq.read_table(files["stage_sync"])
    assert pc.is_null(sync_file.column("joint_1")).to_pylist() == no_joints.tolist()
    # the next stage reads exactly what this one made
    back, ing = pandas_of(store.read_ingest(folder)), pandas_of(ing)
    for col in ing.frames.columns:
        assert back.frames[col].dtype == ing.frames[col].dtype, col
    assert back.frames.equals(ing.frames) and back.deprojected.equals(ing.deprojected)
    assert pandas_of(store.read_sync(tmp_path / "sync", "X").table).equals(pandas_of(synced.table))
    assert pandas_of(store.read_locate(tmp_path / "locate", "X").table).equals(pandas_of(located.table))


def test_the_index_lists_usable_and_failed_recordings_and_refuses_a_half_written_folder(tmp_path):
    ingest = tmp_path / "ingest"
    (ingest / "b").mkdir(parents=True)
    (ingest / "b" / store.META).write_text("{}")
    store.write_failed(ingest / "a", "a", "/x/a.mcap", "a.mcap: not a recording")
    (ingest / ".hidden").mkdir()
    assert store.ingest_failed(ingest / "a") and not store.ingest_failed(ingest / "b")
    index = store.read_index(ingest)
    assert index == {
        "recordings": ["b"],
        "failed": [{"recording": "a", "path": "/x/a.mcap", "error": "a.mcap: not a recording"}],
    }
    assert store.recording_names(ingest) == ["a", "b"]
    (ingest / "c").mkdir()  # neither meta.json nor failed.json: a stage killed mid-write
    with pytest.raises(DataError, match="incomplete ingest output") as err:
        store.read_index(ingest)
    assert "c" in str(err.value)
    with pytest.raises(DataError, match="run the ingest stage"):
        store.read_index(tmp_path / "nothing")


def test_a_missing_or_damaged_stage_file_is_a_data_error_naming_it(tmp_path):
    with pytest.raises(DataError, match="run the stage that writes it") as err:
        store.read_table(tmp_path / "table.parquet")
    assert "table.parquet" in str(err.value)
    (tmp_path / "meta.json").write_text("{not json")
    with pytest.raises(DataError, match=r"cannot read the ingest stage's meta\.json"):
        store.read_json(tmp_path / "meta.json", "the ingest stage's meta.json")


def test_a_camera_model_survives_its_json_round_trip():
    K = np.array([[612.5, 0.0, 321.25], [0.0, 611.0, 238.5], [0.0, 0.0, 1.0]])
    D = np.array([0.08, -0.05, 0.001, -0.002, 0.01])
    cam = CameraModel(640, 480, K, D, "plumb_bob", "camera_color_optical_frame")
    back = store.camera_from_json(yaml.safe_load(yaml.safe_dump(store.camera_to_json(cam))))
    assert (back.width, back.height, back.distortion_model, back.frame_id) == (640, 480, "plumb_bob", cam.frame_id)
    assert np.array_equal(back.K, K) and np.array_equal(back.D, D) and back.K.dtype == np.float64
