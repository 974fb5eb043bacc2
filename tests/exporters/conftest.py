"""The exporters' shared input: one small simulated session run end to end (once for tests/exporters/)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from armpipe_process import REPO, run_armpipe


@pytest.fixture(scope="package")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s simulated session at 320x240, run end to end without training (cwd: its folder)."""
    work = tmp_path_factory.mktemp("export")
    res = run_armpipe("simulate", "X.mcap", "--duration", 2, "--width", 320, "--height", 240, cwd=work)
    assert res.returncode == 0, res.stderr
    res = run_armpipe("run", "X.mcap", "--params", REPO / "params.yaml", "--out", "RUN", "--skip-train", cwd=work)
    assert res.returncode == 0, res.stderr
    return work / "RUN"


@pytest.fixture(scope="package")
def samples(run_dir: Path) -> pd.DataFrame:
    return pd.read_parquet(run_dir / "samples.parquet").sort_values("frame_index").reset_index(drop=True)


@pytest.fixture(scope="package")
def recorded_frames(run_dir: Path) -> dict[int, np.ndarray]:
    """The recording's color images by header stamp, read with mcap_ros2 (not armpipe's readers)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(run_dir.parent / "X.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/camera/color/image_raw"]):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            image = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
            out[stamp] = image if msg.encoding == "rgb8" else image[:, :, ::-1]
    return out


@pytest.fixture
def two_recordings(run_dir: Path, tmp_path: Path) -> Path:
    """A copy of the run (tmp_path/RUN) whose recording X also appears as Y (same file, same frames)."""
    dest = tmp_path / "RUN"
    shutil.copytree(run_dir, dest)
    samples = pd.read_parquet(dest / "samples.parquet")
    samples = pd.concat([samples, samples.assign(recording="Y")], ignore_index=True)
    samples.to_parquet(dest / "samples.parquet")
    summary = json.loads((dest / "qa" / "summary.json").read_text())
    summary["recordings"]["Y"] = summary["recordings"]["X"]
    (dest / "qa" / "summary.json").write_text(json.dumps(summary))
    return dest
