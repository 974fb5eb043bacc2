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


# -- bench/bench_command.py: the whole `armpipe run` as a process -------------------------------------
import bench_command as command  # noqa: E402


@pytest.fixture(scope="module")
def measured(small) -> dict[str, dict]:
    path, frames = small["mcap"]
    return {kind: command.measure(kind, path, frames) for kind in command.KINDS}


def test_the_command_bench_times_every_kind_as_a_process_and_splits_armpipe_by_stage(small, measured) -> None:
    path, frames = small["mcap"]
    assert command.color_frames(path) == frames
    for r in measured.values():
        assert r["frames"] == frames and r["wall_s"] > 0 and r["cpu_s"] > 0 and r["peak_rss_mb"] > 10
    run = measured["armpipe"]
    assert {"ingest -> sync -> locate -> gate", "split", "report"} <= set(run["stages_s"])
    assert 0 < run["startup_s"] < run["wall_s"]
    assert run["startup_s"] + sum(run["stages_s"].values()) == pytest.approx(run["wall_s"], abs=0.01)
    assert run["peak_rss_mb"] > measured["mcap-raw"]["peak_rss_mb"]  # pandas, cv2, the report: not a bare reader


def test_the_command_bench_json_has_every_target_and_the_cpu_split(small, measured) -> None:
    import json

    path, frames = small["mcap"]
    prof = command.profile_in_child(path)
    assert prof["frames"] == frames
    for part in ("read", "detect", "crops", "sync+gate", "outputs"):  # every wrapped call was reached
        assert prof["cpu_s"][part] > 0, part
    by_thread = prof["ingest_cpu_s_by_thread"]  # the threads of ingest, each seen working
    assert {"MainThread", "armpipe-chunk", "armpipe-detect", "armpipe-decode"} <= set(by_thread)
    assert 0 < sum(by_thread.values()) <= prof["cpu_s"]["ingest->gate"] * 1.05 + 0.1  # (clock ticks of 10 ms)
    assert any(name.startswith("page.") for name in prof["report_cumulative_s_by_function"])
    imports = {
        "import_json": command.import_times(
            command.run_child([sys.executable, "-X", "importtime", "-c", "import json"])["stderr"], top=1000
        )
    }
    assert "json" in imports["import_json"]["self_s_by_package"]
    assert "json" in imports["import_json"]["top_level_cumulative_s"]
    labels = ("fixed", "short", "long")
    results = {label: dict(measured) for label in labels}
    results["fixed"] = {"armpipe": measured["armpipe"]}
    lengths = {"fixed": 1.0, "short": 1.0, "long": 4.0}
    body = command.assemble(
        {label: path for label in labels}, {label: frames for label in labels}, lengths, results, prof, imports
    )
    body = json.loads(json.dumps(body))
    assert set(body["targets"]) == set(command.TARGET_IDS)
    for target in body["targets"].values():
        assert set(target) == {"what", "value", "target", "met"}
    assert body["targets"]["naive_ratio"]["value"] == pytest.approx(
        measured["naive"]["wall_s"] / measured["armpipe"]["wall_s"], abs=5e-4
    )  # the JSON rounds to 3 decimals


def test_the_command_bench_verdicts_follow_their_thresholds() -> None:
    def r(wall_s: float, rss: float = 400.0, cpu_s: float | None = None) -> dict:
        return {"fps": 100.0 / wall_s, "wall_s": wall_s, "peak_rss_mb": rss, "cpu_s": cpu_s or wall_s}

    lengths = {"fixed": 1.0, "short": 30.0, "long": 120.0}
    fixed = {"armpipe": {**r(0.5), "fixed_s": 0.45}}
    good = {"fixed": fixed, "short": {"armpipe": r(2.0), "naive": r(4.2), "mcap-raw": r(1.0)}}
    good["long"] = {"armpipe": r(8.0, 420.0, 14.0), "naive": r(16.0), "mcap-raw": r(10.0)}
    good["long"] |= {"armpipe-busy": r(9.0), "mcap-raw-busy": r(11.0)}
    assert all(t["met"] for t in command.summarise(good, lengths, 1.4)["targets"].values())
    bad = {"fixed": {"armpipe": {**r(0.6), "fixed_s": 0.6}}, "short": {**good["short"], "naive": r(3.8)}}
    bad["long"] = {"armpipe": r(8.5, 450.0, 16.0), "naive": r(16.0), "mcap-raw": r(10.0)}
    verdicts = {k: t["met"] for k, t in command.summarise(bad, lengths, 1.6)["targets"].items()}
    assert verdicts == {
        "raw_ratio": False,  # 10 / 8.5 = 1.18
        "raw_ratio_busy": False,  # not measured
        "naive_ratio": False,  # 3.8 / 2
        "fixed_cost_s": False,
        "command_1s_s": False,  # 0.6 s
        "cpu_ms_per_frame": False,
        "cpu_vs_raw": False,  # 16 / 10
        "peak_rss_mb": True,
        "rss_spread": False,  # 450 vs 400
        "time_ratio": False,  # 8.5 / 2 = 4.25
    }
    bad["long"] |= {"armpipe-busy": r(9.0), "mcap-raw-busy": r(10.0)}  # 10 / 9 = 1.11
    assert not command.summarise(bad, lengths, 1.6)["targets"]["raw_ratio_busy"]["met"]


def test_the_command_bench_measures_the_decompression_floor_and_a_batch_of_copies(small, measured) -> None:
    path, frames = small["mcap"]
    floor = command.measure("zstd-floor", path, frames)
    assert 0 < floor["cpu_s"] < measured["armpipe"]["cpu_s"]  # decompressing alone is less than the run
    batch = command.measure("batch", path, frames)
    assert batch["frames"] == command.BATCH_SIZE * frames
    assert batch["cpu_s"] > measured["armpipe"]["cpu_s"]  # four recordings cost more CPU than one
    results = {"fixed": {"armpipe": measured["armpipe"], "batch": batch}, "short": dict(measured)}
    results["short"]["zstd-floor"] = floor
    results["long"] = dict(measured)
    ratios = command.summarise(results, {"fixed": 1.0, "short": 1.0, "long": 4.0}, 5.0)["ratios"]
    added = next(v for k, v in ratios.items() if "each further one adds" in k)
    assert added == pytest.approx((batch["wall_s"] - measured["armpipe"]["wall_s"]) / 3, abs=1e-3)
    beyond = next(v for k, v in ratios.items() if "beyond decompression" in k)
    assert beyond == pytest.approx(5.0 - 1e3 * floor["cpu_s"] / frames, abs=1e-3)


# -- bench/bench_layouts.py: the whole command on other MCAP layouts ----------------------------------
import bench_layouts as layouts_bench  # noqa: E402


def test_the_layouts_bench_rewrites_every_frame_in_every_layout_and_the_command_reads_them(small, tmp_path) -> None:
    """Each rewritten layout holds the source's color frames, armpipe's reader yields them all, and the
    command run on the two most foreign ones (no index, no chunks) leaves a row per frame."""
    import pandas as pd

    from pipeline.readers import open_recording

    path, frames = small["mcap"]
    paths, counted = layouts_bench.rewrite(path, 60.0, tmp_path)
    assert counted == frames and set(paths) == set(layouts_bench.layouts())
    for name, rewritten in paths.items():
        with open_recording(rewritten) as recording:
            assert sum(1 for _ in recording.raw_messages([bench.COLOR])) == frames, name
    killed = paths["zstd-killed"]  # cut before its Data End: counted from its message indexes, as a whole file
    with open_recording(killed) as cut, open_recording(layouts_bench.intact(killed)) as whole:
        assert {n: i.count for n, i in cut.topics().items()} == {n: i.count for n, i in whole.topics().items()}
        assert sum(1 for _ in cut.raw_messages()) == sum(i.count for i in whole.topics().values())
        assert any("ends before its Data End record" in p for p in cut.problems) and not whole.problems
    for name in ("zstd-noindex", "unchunked"):
        run = command.measure("armpipe", paths[name], frames)
        assert run["stages_s"]["ingest -> sync -> locate -> gate"] > 0
        out = tmp_path / f"out-{name}"
        res = command.run_child(command.armpipe_argv(paths[name], out))
        assert res["wall_s"] > 0
        assert len(pd.read_parquet(out / "samples.parquet")) == frames, name
