"""Hostile inputs (issue 25): each class refused with the right exit code and one bounded line naming the
file and the problem, quickly and without expanding what it asks for; outputs are never written over inputs."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from pipeline.io.cache import FORMAT

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "lab_session_demo.mcap"

# nine levels of nine aliases: 9**9 (387 million) strings from a 1 kB file
BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join(["*" + chr(97 + i)] * 9) + "]\n" for i in range(9)
)


def armpipe(argv: list[str], capsys) -> tuple[int, str]:
    """``armpipe ARGV`` in this process: (exit code, stderr)."""
    from pipeline.cli import _main

    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        _main([str(a) for a in argv])
    code = exit_info.value.code
    return (code if isinstance(code, int) else 0), capsys.readouterr().err


def one_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert len(lines[0]) < 400, lines[0][:400]
    return lines[0]


# --- untrusted YAML ----------------------------------------------------------------------------------------


def test_an_alias_bomb_in_a_params_file_is_refused_at_once(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text(BOMB)
    start = time.process_time()
    code, err = armpipe(["run", SAMPLE, "--params", params, "--out", tmp_path / "out"], capsys)
    assert time.process_time() - start < 20  # CPU seconds, a bound on the work (not a timing of the test)
    line = one_line(err)
    assert code == 2 and str(params) in line and "expand to more than" in line
    assert not (tmp_path / "out").exists()


def test_an_alias_bomb_in_a_rosbag2_metadata_yaml_is_refused_at_once(tmp_path, capsys):
    bag = tmp_path / "bomb_bag"
    bag.mkdir()
    nested = "".join("    " + line + "\n" for line in BOMB.splitlines())
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  x:\n" + nested)
    code, err = armpipe(["inspect", bag], capsys)
    line = one_line(err)
    assert code != 0 and str(bag) in line and "metadata.yaml" in line and "expand to more than" in line


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("a: &a [*a]\n", "refers to its own node"),
        ("[" * 400 + "]" * 400 + "\n", "nested deeper than"),
        ("x: *" + "n" * 100_000 + "\n", "undefined alias"),  # the alias's whole name is never quoted
    ],
    ids=["recursive-alias", "deep-nesting", "huge-token"],
)
def test_other_yaml_that_would_blow_up_is_one_bounded_line(tmp_path, capsys, text, problem):
    params = tmp_path / "params.yaml"
    params.write_text(text)
    code, err = armpipe(["run", SAMPLE, "--params", params, "--out", tmp_path / "out"], capsys)
    line = one_line(err)
    assert code == 2 and str(params) in line and problem in line


def test_a_huge_yaml_file_is_refused_unread(tmp_path):
    from pipeline.errors import ConfigError
    from pipeline.params import load_params
    from pipeline.yamlfile import MAX_YAML_BYTES

    params = tmp_path / "params.yaml"
    with params.open("wb") as fh:
        fh.truncate(MAX_YAML_BYTES + 10)
    with pytest.raises(ConfigError, match="larger than"):
        load_params(params)


@pytest.mark.parametrize(
    ("text", "key", "lines"),
    [
        ("gate:\n  allow_rmse: 0.02\n  allow_rmse: 0.5\n", "allow_rmse", (2, 3)),
        ("gate:\n  allow_rmse: 0.02\nsplit:\n  seed: 1\ngate:\n  x_range: 2.0\n", "gate", (1, 5)),
    ],
    ids=["key-in-a-section", "second-section"],
)
def test_a_duplicate_key_in_params_is_refused_naming_it_and_both_lines(tmp_path, capsys, text, key, lines):
    params = tmp_path / "params.yaml"
    params.write_text(f"robot: {ROOT / 'robots' / 'hex7bot_left.yaml'}\n" + text)
    code, err = armpipe(["run", SAMPLE, "--params", params, "--out", tmp_path / "out"], capsys)
    line = one_line(err)
    first, second = (n + 1 for n in lines)  # the robot line comes first
    assert code == 2 and str(params) in line
    assert f"duplicate key '{key}' at lines {first} and {second}" in line


def test_yaml_merge_keys_are_not_duplicates():
    from pipeline.yamlfile import load_yaml_text

    assert load_yaml_text("x: &x {y: 1}\nz:\n  <<: *x\n  y: 2\n") == {"x": {"y": 1}, "z": {"y": 2}}


# --- values at the edges -------------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["pairing_window_s", "max_joint_gap_s", "depth_tolerance_s"])
def test_a_sync_window_past_any_recording_is_refused_naming_the_key(tmp_path, capsys, key):
    params = tmp_path / "params.yaml"
    params.write_text(f"robot: {ROOT / 'robots' / 'hex7bot_left.yaml'}\nsync:\n  {key}: 1.0e+308\n")
    code, err = armpipe(["run", SAMPLE, "--params", params, "--out", tmp_path / "out"], capsys)
    line = one_line(err)
    assert code == 2 and f"sync.{key} must be <=" in line


# --- outputs never over inputs, checked before any work -------------------------------------------------------


def test_run_out_through_a_symlink_into_a_recording_directory_is_refused(tmp_path, capsys):
    bag = tmp_path / "session_bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (tmp_path / "link").symlink_to(bag)
    code, err = armpipe(["run", bag, "--out", tmp_path / "link" / "out"], capsys)
    line = one_line(err)
    assert code == 2 and "inside the input" in line
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml"]


def test_run_out_inside_an_input_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "recs"
    folder.mkdir()
    shutil.copy2(SAMPLE, folder / "a.mcap")
    code, err = armpipe(["run", folder, "--out", folder / "out"], capsys)
    assert code == 2 and "inside the input" in one_line(err)
    assert not (folder / "out").exists()


def test_calibrate_onto_an_existing_file_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("mine")
    missing = tmp_path / "never_read.mcap"  # were a recording read first, this would be the error
    code, err = armpipe(["calibrate", missing, "--out", target], capsys)
    line = one_line(err)
    assert code == 2 and "not a directory" in line and str(target) in line
    assert target.read_text() == "mine"


def test_no_output_may_be_an_input_by_any_name(tmp_path):
    from pipeline.errors import ConfigError
    from pipeline.io.outdir import refuse_writing_over

    rec = tmp_path / "rec.mcap"
    rec.write_bytes(b"x")
    (tmp_path / "alias.mcap").symlink_to(rec)
    (tmp_path / "hard.mcap").hardlink_to(rec)
    for out in (rec, tmp_path / "alias.mcap", tmp_path / "hard.mcap", tmp_path / "sub" / ".." / "rec.mcap"):
        with pytest.raises(ConfigError, match="is the input"):
            refuse_writing_over(out, [rec])
    refuse_writing_over(tmp_path / "other.mcap", [rec])


def test_a_wheel_is_told_pip_commands_not_a_script_it_lacks(monkeypatch, tmp_path):
    from pipeline.exporters import lerobot

    assert "scripts/install_lerobot.sh" in lerobot.install_hint()  # this checkout has the script
    monkeypatch.setattr(lerobot, "__file__", str(tmp_path / "site-packages" / "pipeline" / "exporters" / "x.py"))
    hint = lerobot.install_hint()
    assert "scripts/" not in hint and "pip install --no-deps 'lerobot==" in hint


# --- one run's outputs per --out, all of a piece ---------------------------------------------------------------


def _previous_run(out: Path) -> dict[str, bytes]:
    """A folder as a trained run of an older armpipe left it (no manifest), plus a file of the user's own."""
    files = {
        "samples.parquet": b"old samples",
        "splits/train.parquet": b"old train",
        "qa/summary.json": b'{"armpipe_version": "0.9"}',
        "qa/report.html": b"old report",
        "models/fk.onnx": b"old fk",
        "models/ik.onnx": b"old ik",
        "metrics.json": b"{}",
        "headline.json": b"{}",
        "figures/error_hist_test.png": b"png",
        "notes.txt": b"the user's own",
    }
    for name, data in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(data)
    return files


def _tree(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def test_a_run_with_nothing_usable_leaves_the_previous_outputs_as_they_were(tmp_path, capsys):
    out = tmp_path / "out"
    before = _previous_run(out)
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a recording")
    code, err = armpipe(["run", junk, "--params", ROOT / "params.yaml", "--out", out, "--no-progress"], capsys)
    assert code == 4 and "junk.mcap" in one_line(err)
    # the cache's memo of file digests (by size/mtime/inode) may learn the junk file's digest: it is no output
    memo = f".armpipe-cache/{FORMAT}/hashes.json"
    after = _tree(out)
    assert {k: v for k, v in after.items() if k != memo} == {k: v for k, v in before.items() if k != memo}
    assert set(after) == set(before) | {memo}


def test_a_skip_train_rerun_leaves_no_old_models_beside_new_samples(tmp_path, capsys):
    out = tmp_path / "out"
    _previous_run(out)
    argv = ["run", SAMPLE, "--params", ROOT / "params.yaml", "--out", out, "--skip-train"]
    from pipeline.cli import _main

    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        _main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert exit_info.value.code == 0, captured.err
    # stderr is no terminal here: a plain line per stage, no bars; the console says the QA verdict
    assert "armpipe: stage 1/4: ingest" in captured.err and "armpipe: stage 2/4: calibrate" in captured.err
    assert "armpipe: stage 4/4: report" in captured.err
    assert "\r" not in captured.err and "\x1b[" not in captured.err
    # the sample's one reason since calibration is the default (391 of 450 frames accepted): its small splits
    assert "QA verdict: NEEDS ATTENTION" in captured.out and "  - splits too small" in captured.out
    left = set(_tree(out))
    assert {
        "models/fk.onnx",
        "models/ik.onnx",
        "metrics.json",
        "headline.json",
        "figures/error_hist_test.png",
    }.isdisjoint(left)
    assert not (out / "models").exists() and not (out / "figures").exists()
    assert (out / "notes.txt").read_bytes() == b"the user's own"  # never armpipe's: never removed
    assert {"samples.parquet", "splits/train.parquet", "qa/summary.json", "qa/report.html"} <= left
    # the manifest now says what this run wrote: a second rerun into the folder keeps exactly its own outputs
    (out / "models").mkdir()
    (out / "models" / "mine.onnx").write_bytes(b"user")
    code, err = armpipe(argv, capsys)
    assert code == 0, err
    assert set(_tree(out)) == left | {"models/mine.onnx"}


# --- a recording's file name that UTF-8 cannot hold -----------------------------------------------------------


def test_a_file_name_with_a_newline_and_a_0xff_byte_is_one_failure_line_and_the_batch_goes_on(tmp_path, capsys):
    import os

    folder = tmp_path / "recs"
    folder.mkdir()
    odd = folder / os.fsdecode(b"bad\nna\xffme.mcap")
    shutil.copy2(SAMPLE, odd)
    shutil.copy2(SAMPLE, folder / "good.mcap")
    out = tmp_path / "out"
    code, err = armpipe(["run", folder, "--params", ROOT / "params.yaml", "--out", out, "--skip-train"], capsys)
    lines = [line for line in err.splitlines() if "skipped" in line]
    assert code == 3 and len(lines) == 1, err
    assert "bad\\x0ana\\xffme.mcap" in lines[0] and "not valid UTF-8" in lines[0] and "internal error" not in err
    import json

    summary = json.loads((out / "qa" / "summary.json").read_text(encoding="utf-8"))
    assert summary["recordings"]["good"]["ok"] and not summary["recordings"]["bad\nna\\xffme"]["ok"]
    assert odd.read_bytes() == SAMPLE.read_bytes()


# --- help ---------------------------------------------------------------------------------------------------


def _help(*argv: str) -> str:
    from typer.testing import CliRunner

    from pipeline.cli import app

    res = CliRunner().invoke(app, [*argv, "--help"], prog_name="armpipe", env={"COLUMNS": "200", "TERM": "dumb"})
    assert res.exit_code == 0, res.output
    return res.output


def test_help_shows_each_default_once_describes_every_option_and_hides_old_names():
    run = _help("run")
    assert "[default: params.yaml]" not in run and run.count("default: ./params.yaml") == 1
    assert "Usage: armpipe run [OPTIONS] RECORDING..." in run and "{" not in run
    out_line = next(line for line in run.splitlines() if "--out " in line)
    assert "<path>" in out_line and "<str>" not in out_line
    assert "progress bars on a terminal" in run
    gate = _help("gate")
    assert "--detect" not in gate
    for option in ("--ingest", "--sync", "--locate"):
        line = next(line for line in gate.splitlines() if f"{option} " in line)
        assert "output directory" in line, line
    evaluate = _help("evaluate")
    for option in ("--models", "--splits"):
        line = next(line for line in evaluate.splitlines() if f"{option} " in line)
        assert "directory" in line, line


def test_gate_still_takes_its_old_detect_option():
    from pipeline.cli import _old_spellings

    assert _old_spellings(["gate", "--detect", "d", "--out", "o"]) == ["gate", "--locate", "d", "--out", "o"]
    assert _old_spellings(["gate", "--detect=d"]) == ["gate", "--locate=d"]
    assert _old_spellings(["run", "--detect"]) == ["run", "--detect"]


@pytest.mark.parametrize("option", ["-v", "--quiet"])
def test_a_global_option_after_the_command_says_where_it_goes(tmp_path, capsys, option):
    code, err = armpipe(["run", SAMPLE, "--out", tmp_path / "o", option], capsys)
    assert code == 2 and f"{option} is a global option: it goes before the command" in err


# --- message values at the edges: a problem line each, never a silently changed result -------------------------

TF_STATIC = "/tf_static"


@pytest.fixture(scope="module")
def edge_session():
    from bad_corpus import render_session

    from pipeline.simulate import SimConfig

    return render_session(SimConfig(duration_s=0.6, seed=2, width=160, height=120))  # 18 color frames


@pytest.fixture(scope="module")
def edge_robot(repo_params):
    return repo_params.load_robot()


def _process(session, tmp_path, edit, repo_params, robot, retype=None):
    from bad_corpus import write_session

    from pipeline.run.recording import process_one

    path = tmp_path / "edge.mcap"
    write_session(session, path, "mcap", edit, retype=retype)
    from frames import pandas_of

    return pandas_of(process_one(str(path), repo_params, robot))


def _problems(result) -> list[str]:
    from pipeline.records import RecordingResult

    assert isinstance(result, RecordingResult), getattr(result, "error", result)
    return [str(p) for p in (result.summary.problems or ())]


@pytest.mark.parametrize(
    ("k", "problem"),
    [
        ((0.0,) * 9, "focal lengths fx=0, fy=0"),
        ((-200.0, 0.0, 80.0, 0.0, 200.0, 60.0, 0.0, 0.0, 1.0), "focal lengths fx=-200, fy=200"),
        ((float("nan"), 0.0, 80.0, 0.0, 200.0, 60.0, 0.0, 0.0, 1.0), "not finite"),
    ],
    ids=["K-all-zeros", "negative-focal-length", "NaN-in-K"],
)
def test_a_camera_info_that_cannot_place_the_led_fails_the_recording_naming_it(
    edge_session, tmp_path, repo_params, edge_robot, k, problem
):
    from dataclasses import replace

    import numpy as np
    from bad_corpus import CAMERA_INFO

    from pipeline.records import Failure
    from pipeline.simulate.messages import CameraInfoRecord

    def edit(topic, log_ns, record, i):
        if topic == CAMERA_INFO and isinstance(record, CameraInfoRecord):
            record = replace(record, k=np.array(k, dtype=np.float64))
        yield topic, log_ns, record

    result = _process(edge_session, tmp_path, edit, repo_params, edge_robot)
    assert isinstance(result, Failure), "a camera without a usable K must not give positions"
    assert "edge.mcap" in result.error and CAMERA_INFO in result.error and problem in result.error
    assert len(result.error) < 300


def test_a_depth_image_smaller_than_the_color_image_is_never_read_at_color_pixels(
    edge_session, tmp_path, repo_params, edge_robot
):
    from dataclasses import replace

    import numpy as np
    from bad_corpus import DEPTH

    from pipeline.simulate.messages import ImageRecord

    def edit(topic, log_ns, record, i):
        if topic == DEPTH and isinstance(record, ImageRecord):
            pixels = np.asarray(record.data).view(np.uint16).reshape(record.height, record.width)[::2, ::2].copy()
            h, w = pixels.shape
            record = replace(record, height=h, width=w, step=w * 2, data=pixels.view(np.uint8).reshape(-1))
        yield topic, log_ns, record

    result = _process(edge_session, tmp_path, edit, repo_params, edge_robot)
    problems = _problems(result)
    assert any("depth image is 80 x 60, the color camera_info 160 x 120: not aligned to color" in p for p in problems)
    assert set(result.samples["status"]) <= {"depth_invalid", "led_not_found"}  # no position from the wrong pixels


def _tf_edit(change):
    from dataclasses import replace

    from pipeline.simulate.messages import TFMessageRecord

    def edit(topic, log_ns, record, i):
        if topic == TF_STATIC and isinstance(record, TFMessageRecord):
            record = replace(record, transforms=change(record.transforms))
        yield topic, log_ns, record

    return edit


@pytest.fixture(scope="module")
def edge_baseline(edge_session, tmp_path_factory, repo_params, edge_robot):
    return _process(edge_session, tmp_path_factory.mktemp("baseline"), None, repo_params, edge_robot)


def test_a_tf_static_edge_that_closes_a_cycle_is_ignored_with_a_problem(
    edge_session, edge_baseline, tmp_path, repo_params, edge_robot
):
    from dataclasses import replace

    import pandas as pd

    def close_the_loop(transforms):
        last = transforms[-1]  # camera_link -> optical: the optical frame back to world, off by a metre
        closing = replace(
            last,
            header=replace(last.header, frame_id=last.child_frame_id),
            child_frame_id=transforms[0].header.frame_id,
            translation=(1.0, 1.0, 1.0),
        )
        return (*transforms, closing)

    result = _process(edge_session, tmp_path, _tf_edit(close_the_loop), repo_params, edge_robot)
    problems = _problems(result)
    assert any(p.startswith(f"topic {TF_STATIC}: transform ") and "closes a cycle" in p for p in problems), problems
    columns = ["status", "depth_3D_x", "depth_3D_y", "depth_3D_z", "rmse"]
    pd.testing.assert_frame_equal(result.samples[columns], edge_baseline.samples[columns])  # the real chain kept


def test_a_nan_quaternion_in_tf_static_is_named_and_the_recording_kept(edge_session, tmp_path, repo_params, edge_robot):
    from dataclasses import replace

    def nan_rotation(transforms):
        return (replace(transforms[0], rotation_xyzw=(float("nan"), 0.0, 0.0, 1.0)), *transforms[1:])

    result = _process(edge_session, tmp_path, _tf_edit(nan_rotation), repo_params, edge_robot)
    problems = _problems(result)
    assert any(
        p.startswith(f"topic {TF_STATIC}: transform world -> ") and "not a rigid transform" in p for p in problems
    ), problems
    assert any("camera pose taken from params" in p for p in problems)  # as for a missing edge
    assert len(result.samples) == 18


def _png_header(width: int, height: int) -> bytes:
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    idat = b"IDAT" + zlib.compress(b"\0" * 1000)
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
        + struct.pack(">I", len(idat) - 4)
        + idat
        + struct.pack(">I", zlib.crc32(idat))
    )


def test_a_compressed_frame_that_declares_a_huge_size_is_not_decoded_and_says_so(
    edge_session, tmp_path, repo_params, edge_robot
):
    import cv2
    import numpy as np
    from bad_corpus import COLOR

    from pipeline.simulate.messages import CompressedImageRecord, ImageRecord

    def edit(topic, log_ns, record, i):
        if topic == COLOR and isinstance(record, ImageRecord):
            pixels = np.asarray(record.data).reshape(record.height, record.width, 3)
            png = _png_header(20000, 20000) if i == 3 else cv2.imencode(".png", pixels[..., ::-1])[1].tobytes()
            record = CompressedImageRecord(record.header, "png", np.frombuffer(png, dtype=np.uint8))
        yield topic, log_ns, record

    result = _process(
        edge_session, tmp_path, edit, repo_params, edge_robot, retype={COLOR: "sensor_msgs/msg/CompressedImage"}
    )
    problems = _problems(result)
    assert any(
        "1 color frames could not be decoded (first: the image's header declares 20000 x 20000 pixels" in p
        for p in problems
    ), problems


def test_image_headers_give_their_declared_size():
    import cv2
    import numpy as np

    from pipeline.vision.imagesize import declared_size, size_problem

    for ext in (".png", ".jpg"):
        data = cv2.imencode(ext, np.zeros((37, 53, 3), np.uint8))[1].tobytes()
        assert declared_size(data) == (53, 37)
        assert size_problem(data, (53, 37)) is None
    assert "past the limit" in size_problem(_png_header(20000, 20000))
    assert "camera_info 160 x 120" in size_problem(_png_header(1920, 1080), (160, 120))
    assert declared_size(b"\xff\xd8\xff") is None and declared_size(b"garbage") is None
    tiff = cv2.imencode(".tiff", np.zeros((8, 8, 3), np.uint8))[1].tobytes()  # OpenCV would decode it
    assert "neither PNG nor JPEG" in size_problem(tiff)


@pytest.mark.parametrize(
    "argv",
    [
        ["ingest", SAMPLE],
        ["sync", "--ingest", "never_read"],
        ["locate", "--ingest", "never_read"],
        ["split", "--samples", "never_read.parquet"],
        ["train", "--splits", "never_read"],
        ["evaluate", "--models", "never_read", "--splits", "never_read"],
        ["report", "--data", "never_read"],
    ],
    ids=lambda argv: argv[0],
)
def test_every_stage_checks_its_out_before_any_work(tmp_path, capsys, argv):
    target = tmp_path / "taken"
    target.write_text("mine")
    code, err = armpipe([*argv, "--out", target, "--params", ROOT / "params.yaml"], capsys)
    line = one_line(err)
    assert code == 2 and str(target) in line and "not a directory" in line
    assert target.read_text() == "mine"


def test_gate_refuses_a_directory_or_an_input_as_its_out_file(tmp_path, capsys):
    base = ["gate", "--ingest", tmp_path / "i", "--sync", tmp_path / "s", "--locate", tmp_path / "l"]
    code, err = armpipe([*base, "--out", tmp_path], capsys)
    assert code == 2 and "is a directory" in one_line(err)
    (tmp_path / "i").mkdir()
    code, err = armpipe([*base, "--out", tmp_path / "i" / "gated.parquet"], capsys)
    assert code == 2 and "inside the input" in one_line(err)


def test_training_shows_its_epochs_without_verbose(capsys):
    import logging

    from pipeline import logs
    from pipeline.run.terminal import _training_progress

    logs.configure("normal")
    train_log = logging.getLogger("pipeline.learning.train")

    def epochs(n: int) -> None:
        for epoch in range(1, n + 1):
            train_log.info("epoch %d/%d: train loss %.3g, val loss %.3g", epoch, n, 0.5, 0.6)

    capsys.readouterr()
    with _training_progress(None, lines=True):  # stderr is no terminal: about every tenth epoch, a line
        epochs(20)
    err = capsys.readouterr().err
    shown = [line for line in err.splitlines() if line.startswith("armpipe: train: epoch ")]
    assert [line.split()[3].rstrip(":") for line in shown] == ["1/20", *(f"{e}/20" for e in range(2, 21, 2))], err

    class Bar:
        label = ""

        def set_postfix_str(self, text: str) -> None:
            self.label = text

    bar = Bar()
    with _training_progress(bar, lines=False):  # a terminal: on the stage bar, nothing else printed
        epochs(3)
    assert bar.label.startswith("train: epoch 3/3") and capsys.readouterr().err == ""
    epochs(1)  # outside a run: as before (not shown without -v)
    assert capsys.readouterr().err == ""
