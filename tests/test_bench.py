"""The pipeline benchmark's measurements count what they claim to, and its verdicts follow its targets.

Speeds are not asserted here (they live in bench/, not in timed tests); what is asserted is that every kind
the benchmark times reads every color frame of a small simulated recording, in process and through the
``--measure`` child it really runs, and that the summary marks targets met or missed correctly.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pipeline.simulate import SimConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import bench_pipeline as bench  # noqa: E402  (bench/ is not a package)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int]]:
    folder = tmp_path_factory.mktemp("bench")
    out = {}
    for fmt, name in (("mcap", "small.mcap"), ("bag", "small.bag")):
        result = simulate_session(folder / name, SimConfig(duration_s=1.0, seed=3, width=424, height=240, fmt=fmt))
        out[fmt] = (result.recording, result.n_frames)
    return out


@pytest.mark.parametrize("kind", ["mcap-raw", "mcap-raw-crc", "armpipe-raw", "pipeline", "naive"])
def test_every_kind_reads_every_color_frame_of_an_mcap(kind: str, small) -> None:
    path, frames = small["mcap"]
    assert bench._prepare(kind, path)() == frames


@pytest.mark.parametrize("kind", ["rosbags-raw", "pipeline", "naive"])
def test_every_kind_reads_every_color_frame_of_a_bag(kind: str, small) -> None:
    path, frames = small["bag"]
    assert bench._prepare(kind, path)() == frames


def test_a_measurement_runs_in_its_own_process_and_reports_its_figures(small) -> None:
    path, frames = small["mcap"]
    result = bench.measure_in_child("armpipe-raw", path)
    assert result["frames"] == frames
    assert result["wall_s"] > 0 and result["fps"] == pytest.approx(frames / result["wall_s"])
    assert result["peak_rss_mb"] >= result["rss_ready_mb"] > 0


def _results(pipeline_fps: float, naive_fps: float, long_wall_s: float, long_rss_mb: float) -> dict:
    def figure(fps: float, wall_s: float = 1.0, rss: float = 300.0) -> dict:
        return {"fps": fps, "wall_s": wall_s, "peak_rss_mb": rss}

    kinds = {"mcap-raw": 100.0, "mcap-raw-crc": 90.0, "armpipe-raw": 150.0, "batch-2": 95.0, "rosbags-raw": 100.0}
    results = {}
    for label in ("raw", "jpeg", "bag"):
        results[label] = {kind: figure(fps) for kind, fps in kinds.items()}
        results[label]["pipeline"] = figure(pipeline_fps)
        results[label]["naive"] = figure(naive_fps)
    results["short"] = {"pipeline": figure(100.0, wall_s=10.0, rss=300.0)}
    results["long"] = {"pipeline": figure(100.0, wall_s=long_wall_s, rss=long_rss_mb)}
    return results


def test_targets_are_met_or_missed_by_their_own_thresholds() -> None:
    cases = bench.cases(quick=False)
    met = bench.summarise(_results(85.0, 40.0, 40.0, 320.0), cases)["targets"]
    assert all(t["met"] for t in met.values()), met
    missed = bench.summarise(_results(75.0, 40.0, 45.0, 340.0), cases)["targets"]
    verdicts = {name.split(" (")[0]: t["met"] for name, t in missed.items()}
    assert verdicts == {
        "ingest->gate >= 0.8x raw mcap iteration": False,  # 75 / 100
        ">= 2x the naive script": False,  # 75 / 40
        "peak RSS < 1 GB": True,
        "peak RSS 30 s vs 120 s within 10 %": False,  # 340 vs 300
        "time 120 s / 30 s <= 4.20": False,  # 45 / 10
    }
