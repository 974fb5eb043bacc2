"""A corpus of bad inputs, end to end through the command line (issue 5 item 5).

Every input that cannot be used must end in one line naming it and why, never a traceback; damage must
leave the readable part processed with a note of what was lost; a usable recording with a defect must
keep one row per color frame and say what was wrong. The corpus (tests/bad_corpus.py) is built once per
module: files that are not recordings, copies of a realistic session cut at 10/50/90 % or with bytes
flipped inside a compressed chunk, and short sessions with one message-level defect each, all in every
format. One `armpipe run` takes the whole corpus plus a good session; the per-case tests read its
qa/summary.json, samples.parquet and stderr. `armpipe inspect` runs through the CLI's entry point
in-process (the subprocess start costs more than the inspection) and, for a few cases, as a subprocess.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from bad_corpus import (
    CAMERA_INFO,
    COLOR,
    FORMATS,
    JOINT_STATES,
    STRING_TYPE,
    Edit,
    Session,
    backward_stamps,
    bag_chunks,
    color_as_string,
    copy_recording,
    duplicate_stamps,
    flip_middle_chunk,
    hash_tree,
    mcap_chunks,
    nan_joints,
    random_bytes,
    readable_bag_color_count,
    readable_mcap_color_count,
    readable_sqlite_color_count,
    recording_path,
    render_session,
    short_image_data,
    step_below_row,
    storage_file,
    truncate,
    without_joint,
    write_bytes,
    write_session,
)

from pipeline import cli
from pipeline.io.tables import STATUSES
from pipeline.simulate import SimConfig, simulate_session

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "params.yaml"
ARMPIPE = [sys.executable, "-m", "pipeline.cli"]
RUN_OPTIONS = ["--params", str(PARAMS), "--skip-train", "--no-progress"]
TRUNCATIONS = (0.1, 0.5, 0.9)
FLIP_FORMATS = ("mcap", "mcap-ros1", "bag", "rosbag2-mcap")  # rosbag2 sqlite3 has no compressed chunks
DEFECT_FORMATS = FORMATS
TINY = {"width": 160, "height": 120}
DEFECT_SESSION = SimConfig(duration_s=0.6, seed=2, **TINY)  # 18 color frames
DEFECT_FRAMES = 18
SHORT_EVERY = 3  # short_data_some: every third color image is short
N_SHORT = len(range(0, DEFECT_FRAMES, SHORT_EVERY))
DAMAGE_SESSION = SimConfig(duration_s=1.5, seed=1, **TINY)
OTHER_JOINT = "(gripper|joint_[12456])"  # a message without joint_3 lists the six others, in the simulator's order

# -- known gaps in the product (strict xfails: the lead flips them when the fix lands) --------------------------
XFAIL_RUN_PROBLEMS: dict[str, str] = {}
XFAIL_RUN_ROWS: dict[str, str] = {}
XFAIL_TRUNCATION: dict[tuple[str, float], str] = {}
XFAIL_NOT_RECORDINGS: dict[str, str] = {}
XFAIL_INSPECT: dict[str, str] = {}


def _params(values, xfails: dict, ids=None) -> list:
    """``pytest.param`` per value (a tuple for several arguments), strict-xfail where ``xfails`` names it."""
    out = []
    for value in values:
        reason = xfails.get(value) or (xfails.get(value[0]) if isinstance(value, tuple) else None)
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(*(value if isinstance(value, tuple) else (value,)), marks=marks))
    return out


# -- what each case must give ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Defect:
    """A session with one message-level defect: how to make it and what `run` and `inspect` must say."""

    edit: Edit | None
    usable: bool
    reason: str  # regex: the one-line error (unusable) or one problem line in summary.json (usable)
    inspect: str  # regex: one problem line of `armpipe inspect --json`
    retype: dict[str, str] = field(default_factory=dict)
    drop: tuple[str, ...] = ()


DEFECTS: dict[str, Callable[[], Defect]] = {
    "color_string": lambda: Defect(
        color_as_string,
        False,
        rf"topic {COLOR}: has type {STRING_TYPE}, expected sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage",
        rf"topic {COLOR} \(color\) has type {STRING_TYPE}",
        retype={COLOR: STRING_TYPE},
    ),
    "short_data_some": lambda: Defect(
        short_image_data(every=SHORT_EVERY),
        True,
        rf"{N_SHORT} color frames could not be decoded \(first: 160x120 rgb8 image: 57120 bytes of data, step x "
        r"height needs 57600\)",
        rf"topic {COLOR}: {N_SHORT} .*(57120 bytes|size|step)",
    ),
    "short_data_all": lambda: Defect(
        short_image_data(every=1),
        False,
        rf"topic {COLOR}: 160x120 rgb8 image: 57120 bytes of data, step x height needs 57600",
        rf"topic {COLOR}: {DEFECT_FRAMES} .*(57120 bytes|size|step)",
    ),
    "step_below_row": lambda: Defect(
        step_below_row,
        False,
        rf"topic {COLOR}: 160x120 rgb8 image: step 479 is less than a row \(480 bytes\)",
        rf"topic {COLOR}: {DEFECT_FRAMES} .*step 479",
    ),
    "nan_some": lambda: Defect(
        nan_joints(every=4),
        True,
        r"\d+ joint_states samples with NaN positions were skipped",
        rf"topic {JOINT_STATES}: \d+ .*NaN",
    ),
    "nan_all": lambda: Defect(
        nan_joints(every=1),
        False,
        rf"topic {JOINT_STATES}: no usable joint_states samples \(all missing or NaN\)",
        rf"topic {JOINT_STATES}: \d+ .*NaN",
    ),
    "dup_joint_stamps": lambda: Defect(
        duplicate_stamps(JOINT_STATES, every=5),
        True,
        rf"(joint_states|{JOINT_STATES}).*duplicate",
        rf"topic {JOINT_STATES}: .*duplicate",
    ),
    "back_joint_stamps": lambda: Defect(
        backward_stamps(JOINT_STATES, every=10, back_ns=30_000_000),
        True,
        rf"(joint_states|{JOINT_STATES}).*backward",
        rf"topic {JOINT_STATES}: header stamp goes backwards",
    ),
    "dup_color_stamps": lambda: Defect(
        duplicate_stamps(COLOR, every=7),
        True,
        rf"(color|{COLOR}).*duplicate",
        rf"topic {COLOR}: .*duplicate",
    ),
    "back_color_stamps": lambda: Defect(
        backward_stamps(COLOR, every=7, back_ns=50_000_000),
        True,
        rf"(color|{COLOR}).*backward",
        rf"topic {COLOR}: header stamp goes backwards",
    ),
    "no_joint_3": lambda: Defect(
        without_joint("joint_3"),
        False,
        rf"topic {JOINT_STATES}: JointState lacks joints joint_3 \(it has {OTHER_JOINT}(, {OTHER_JOINT}){{5}}\)",
        rf"topic {JOINT_STATES}: .*joint_3",
    ),
    "no_joint_3_sometimes": lambda: Defect(
        without_joint("joint_3", every=10),
        True,
        rf"(joint_states|{JOINT_STATES}).*joint_3",
        rf"topic {JOINT_STATES}: .*joint_3",
    ),
    "no_joint_states_topic": lambda: Defect(
        None,
        False,
        rf"missing configured topic {JOINT_STATES} \(joint_states\)",
        rf"missing required topic {JOINT_STATES} \(joint_states\)",
        drop=(JOINT_STATES,),
    ),
    "no_camera_info": lambda: Defect(
        None,
        False,
        rf"missing configured topic {CAMERA_INFO} \(camera_info\)",
        rf"missing required topic {CAMERA_INFO} \(camera_info\)",
        drop=(CAMERA_INFO,),
    ),
}

# Files that are not recordings: name -> (make(folder, base recordings) -> path, one-line reason regex).
NOT_RECORDINGS: dict[str, tuple[Callable[[Path, dict[str, Path]], Path], str]] = {
    "empty_mcap": (lambda d, _: write_bytes(d / "empty_mcap.mcap", b""), r"empty file"),
    "empty_bag": (lambda d, _: write_bytes(d / "empty_bag.bag", b""), r"empty file"),
    "random_mcap": (
        lambda d, _: write_bytes(d / "random_mcap.mcap", random_bytes(65536, 1)),
        r"not a recording \(expected an MCAP file, a ROS 1 bag or a rosbag2 directory\)",
    ),
    "random_bag": (
        lambda d, _: write_bytes(d / "random_bag.bag", random_bytes(65536, 2)),
        r"not a recording \(expected an MCAP file, a ROS 1 bag or a rosbag2 directory\)",
    ),
    "mcap_magic_then_random": (
        lambda d, _: write_bytes(d / "mcap_magic_then_random.mcap", random_bytes(65536, 3, b"\x89MCAP0\r\n")),
        r"not a readable MCAP file",
    ),
    "bag_magic_then_random": (
        lambda d, _: write_bytes(d / "bag_magic_then_random.bag", random_bytes(65536, 4, b"#ROSBAG V2.0\n")),
        r"(ROS 1 bag|bag header|bag index)",
    ),
    "rosbag2_random_storage": (
        lambda d, base: _rosbag2_with_random_storage(d / "rosbag2_random_storage", base["rosbag2"]),
        r"(?i)not an? sqlite",
    ),
    "rosbag2_empty_metadata": (
        lambda d, _: _rosbag2_empty_metadata(d / "rosbag2_empty_metadata"),
        r"metadata.yaml has no rosbag2_bagfile_information: not a rosbag2 recording",
    ),
}


def _rosbag2_with_random_storage(target: Path, base: Path) -> Path:
    copy_recording(base, target)
    storage = storage_file(target)
    storage.write_bytes(random_bytes(storage.stat().st_size // 4, 5))
    return target


def _rosbag2_empty_metadata(target: Path) -> Path:
    target.mkdir()
    (target / "metadata.yaml").write_text("", encoding="utf-8")
    return target


def _stem(kind: str, fmt: str) -> str:
    return f"{kind}_{fmt.replace('-', '_')}"


# -- the corpus and one run over it ------------------------------------------------------------------------------
@dataclass
class Built:
    """One recording of the corpus and what it must give."""

    path: Path
    usable: bool = True
    color_stamps: list[int] | None = None  # the color header stamps written (every one must get a row)
    frames: int | None = None  # rows expected when it is usable
    lost_frames: int = 0  # color frames in a damaged chunk
    lost_chunk_offset: int | None = None  # where that chunk starts in its storage file


@dataclass
class Corpus:
    root: Path
    good: Path
    good_frames: int
    cases: dict[str, Built]
    hashes_before: dict[str, str]

    def paths(self, names) -> list[Path]:
        return [self.cases[name].path for name in names]


def _color_stamps(session: Session) -> list[int]:
    return [record.header.stamp_ns for topic, _, record in session.messages if topic == COLOR]  # type: ignore[union-attr]


def _build_defects(root: Path) -> dict[str, Built]:
    session = render_session(DEFECT_SESSION)
    built: dict[str, Built] = {}
    for kind, make in DEFECTS.items():
        for fmt in DEFECT_FORMATS:
            defect = make()  # edits may keep state (the previous stamp): a fresh one per recording
            path = recording_path(root, kind, fmt)
            stamps: list[int] = []

            def edit(topic, log_ns, record, i, inner=defect.edit, stamps=stamps):
                out = inner(topic, log_ns, record, i) if inner is not None else [(topic, log_ns, record)]
                for item in out:
                    if item[0] == COLOR and hasattr(item[2], "header"):
                        stamps.append(item[2].header.stamp_ns)
                    yield item

            write_session(session, path, fmt, edit, retype=defect.retype, drop=defect.drop)
            built[_stem(kind, fmt)] = Built(path, defect.usable, stamps, len(stamps))
    return built


def _build_damage(root: Path) -> tuple[dict[str, Built], dict[str, Path]]:
    session = render_session(DAMAGE_SESSION)
    all_stamps = _color_stamps(session)
    base_dir = root / "intact"
    base_dir.mkdir()
    scratch = root / "scratch"
    scratch.mkdir()
    bases = {}
    for fmt in FORMATS:
        bases[fmt] = recording_path(base_dir, "base", fmt)
        write_session(session, bases[fmt], fmt)
    built: dict[str, Built] = {}
    for fmt in FORMATS:
        for fraction in TRUNCATIONS:
            path = copy_recording(bases[fmt], recording_path(root, f"cut{int(fraction * 100)}", fmt))
            size = truncate(path, fraction)
            if fmt in ("mcap", "mcap-ros1", "rosbag2-mcap"):
                readable = readable_mcap_color_count(storage_file(path))
            elif fmt == "bag":
                readable = readable_bag_color_count(bag_chunks(bases[fmt]), size)
            else:
                readable = readable_sqlite_color_count(storage_file(path), scratch)
            built[_stem(f"cut{int(fraction * 100)}", fmt)] = Built(path, readable > 0, all_stamps, readable)
        if fmt in FLIP_FORMATS:
            path = copy_recording(bases[fmt], recording_path(root, "flipped", fmt))
            span = flip_middle_chunk(path, fmt)
            built[_stem("flipped", fmt)] = Built(
                path, True, all_stamps, len(all_stamps), span.color_messages, span.offset
            )
    return built, bases


def _build_not_recordings(root: Path, bases: dict[str, Path]) -> dict[str, Built]:
    folder = root / "not_recordings"
    folder.mkdir()
    return {name: Built(make(folder, bases), False) for name, (make, _) in NOT_RECORDINGS.items()}


def _build_corpus(root: Path) -> Corpus:
    good = simulate_session(root / "good" / "good_session.mcap", SimConfig(duration_s=1.0, seed=5, **TINY))
    cases = _build_defects(root)
    damage, bases = _build_damage(root)
    cases.update(damage)
    cases.update(_build_not_recordings(root, bases))
    hashes = hash_tree(good.recording)
    for built in cases.values():
        hashes.update(hash_tree(built.path))
    return Corpus(root, good.recording, good.n_frames, cases, hashes)


@dataclass
class RunResult:
    returncode: int
    stderr: str
    stdout: str
    summary: dict[str, Any]
    samples: pd.DataFrame


def _run(paths: list[Path], out: Path) -> RunResult:
    res = subprocess.run(
        [*ARMPIPE, "run", *map(str, paths), *RUN_OPTIONS, "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return _outputs(res.returncode, res.stderr, res.stdout, out)


def _outputs(returncode: int, stderr: str, stdout: str, out: Path) -> RunResult:
    summary_path = out / "qa" / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    samples = pd.read_parquet(out / "samples.parquet") if (out / "samples.parquet").is_file() else pd.DataFrame()
    return RunResult(returncode, stderr, stdout, summary, samples)


@contextmanager
def _exclusive(lock: Path) -> Iterator[None]:
    with lock.open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _session_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder shared by every pytest-xdist worker of this test session (a worker's basetemp is its child)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Corpus, RunResult]:
    """The corpus and one `armpipe run` over all of it plus a good session, made once per test session:
    under `pytest -n`, the first worker builds and runs, the others wait on the lock and read its manifest."""
    shared = _session_dir(tmp_path_factory) / "bad_inputs"
    manifest = shared / "manifest.json"
    with _exclusive(shared.with_suffix(".lock")):
        if not manifest.is_file():
            shutil.rmtree(shared, ignore_errors=True)  # a worker that failed half-way
            shared.mkdir()
            corpus = _build_corpus(shared / "corpus")
            paths = [corpus.good, *(built.path for built in corpus.cases.values())]
            res = _run(paths, shared / "batch")
            record = {
                "corpus": {
                    "root": str(corpus.root),
                    "good": str(corpus.good),
                    "good_frames": corpus.good_frames,
                    "cases": {name: {**asdict(b), "path": str(b.path)} for name, b in corpus.cases.items()},
                    "hashes_before": corpus.hashes_before,
                },
                "batch": {"returncode": res.returncode, "stderr": res.stderr, "stdout": res.stdout},
            }
            manifest.write_text(json.dumps(record), encoding="utf-8")
        record = json.loads(manifest.read_text(encoding="utf-8"))
    c = record["corpus"]
    corpus = Corpus(
        Path(c["root"]),
        Path(c["good"]),
        c["good_frames"],
        {name: Built(**{**b, "path": Path(b["path"])}) for name, b in c["cases"].items()},
        c["hashes_before"],
    )
    return corpus, _outputs(**record["batch"], out=shared / "batch")


@pytest.fixture(scope="module")
def corpus(prepared: tuple[Corpus, RunResult]) -> Corpus:
    return prepared[0]


@pytest.fixture(scope="module")
def batch(prepared: tuple[Corpus, RunResult]) -> RunResult:
    """Every bad input plus one good session, in one `armpipe run`."""
    return prepared[1]


def _record(batch: RunResult, name: str) -> dict[str, Any]:
    assert name in batch.summary.get("recordings", {}), f"{name} missing from summary.json; stderr: {batch.stderr}"
    return batch.summary["recordings"][name]


def _stderr_lines_naming(batch: RunResult, path: Path) -> list[str]:
    """The lines that name ``path`` (or a file inside it, for a rosbag2 directory)."""
    return [line for line in batch.stderr.splitlines() if f"{path}:" in line or f"{path}/" in line]


def _assert_failed_with_one_line(batch: RunResult, name: str, path: Path, reason: str) -> None:
    rec = _record(batch, name)
    assert rec["ok"] is False, f"{name} was used: {rec.get('problems')}"
    assert rec["frames"] == 0 and sum(rec["counts"].values()) == 0
    assert "\n" not in rec["error"]
    assert re.search(reason, rec["error"]), rec["error"]
    assert rec["error"].startswith(str(path)), rec["error"]  # the file first, then the topic, then the problem
    assert "unexpected" not in rec["error"] and "internal error" not in rec["error"], rec["error"]
    assert any(re.search(reason, p) for p in rec["problems"])
    lines = _stderr_lines_naming(batch, path)
    assert lines == [f"armpipe: skipped {rec['error']}"], lines
    assert name not in set(batch.samples["recording"])


def _assert_rows_for_every_frame(batch: RunResult, name: str, built: Built) -> pd.DataFrame:
    rec = _record(batch, name)
    assert rec["ok"] is True, rec.get("error")
    assert rec["error"] is None
    rows = batch.samples[batch.samples["recording"] == name]
    assert rec["frames"] == len(rows)
    assert set(rows["status"]) <= set(STATUSES)
    assert rec["counts"] == rows["status"].value_counts().reindex(STATUSES, fill_value=0).to_dict()
    assert all("\n" not in p for p in rec["problems"])
    return rows


# -- the batch as a whole ----------------------------------------------------------------------------------------
def test_a_batch_of_every_bad_input_and_one_good_session_exits_3_and_uses_the_good_one(corpus, batch) -> None:
    assert batch.returncode == 3, batch.stderr[-3000:]
    assert "Traceback" not in batch.stderr + batch.stdout
    good = _record(batch, "good_session")
    assert good["ok"] is True and good["problems"] == []
    assert good["frames"] == corpus.good_frames == int((batch.samples["recording"] == "good_session").sum())
    truth = pd.read_parquet(corpus.good.with_name("good_session.truth.parquet"))
    rows = batch.samples[batch.samples["recording"] == "good_session"]
    assert sorted(rows["stamp_ns"]) == sorted(truth["stamp_ns"])
    failed = [name for name, rec in batch.summary["recordings"].items() if not rec["ok"]]
    assert batch.summary["totals"]["failed"] == len(failed)
    assert batch.summary["totals"]["recordings"] == len(corpus.cases) + 1


def test_every_line_on_stderr_is_one_armpipe_message(batch) -> None:
    """No warnings, progress bars or stack frames between the per-recording lines."""
    lines = [line for line in batch.stderr.splitlines() if line.strip()]
    assert lines, "a batch with failures says so on stderr"
    assert all(line.startswith("armpipe: ") for line in lines), [
        line for line in lines if not line.startswith("armpipe: ")
    ]


def test_recordings_are_byte_identical_after_the_run(corpus, batch) -> None:
    after = hash_tree(corpus.good)
    for built in corpus.cases.values():
        after.update(hash_tree(built.path))
    assert after == corpus.hashes_before


def test_nothing_usable_exits_4_with_exactly_one_line(corpus, tmp_path) -> None:
    """(A batch of several unusable recordings is tests/run/test_chain.py's; one here keeps the pool out.)"""
    name = _stem("color_string", "bag")
    result = _run(corpus.paths([name]), tmp_path / "out")
    assert result.returncode == 4, result.stderr
    error = result.summary["recordings"][name]["error"]
    assert result.stderr.splitlines() == [f"armpipe: skipped {error}"]
    assert re.search(DEFECTS["color_string"]().reason, error)
    assert result.summary["totals"]["frames"] == 0 and len(result.samples) == 0


def test_a_damaged_but_usable_recording_alone_exits_0(corpus, tmp_path) -> None:
    name = _stem("cut50", "mcap")
    result = _run(corpus.paths([name]), tmp_path / "out")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert len(result.samples) == corpus.cases[name].frames


# -- per case -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", _params(NOT_RECORDINGS, XFAIL_NOT_RECORDINGS))
def test_a_file_that_is_not_a_recording_fails_with_its_reason(corpus, batch, name: str) -> None:
    _assert_failed_with_one_line(batch, name, corpus.cases[name].path, NOT_RECORDINGS[name][1])


UNUSABLE_DEFECTS = [kind for kind, make in DEFECTS.items() if not make().usable]
USABLE_DEFECTS = [kind for kind, make in DEFECTS.items() if make().usable]


@pytest.mark.parametrize(("kind", "fmt"), _params([(k, f) for k in UNUSABLE_DEFECTS for f in DEFECT_FORMATS], {}))
def test_an_unusable_defect_fails_with_its_one_line_reason(corpus, batch, kind: str, fmt: str) -> None:
    name = _stem(kind, fmt)
    _assert_failed_with_one_line(batch, name, corpus.cases[name].path, DEFECTS[kind]().reason)


@pytest.mark.parametrize(
    ("kind", "fmt"), _params([(k, f) for k in USABLE_DEFECTS for f in DEFECT_FORMATS], XFAIL_RUN_ROWS)
)
def test_a_usable_defect_keeps_one_row_per_color_frame(corpus, batch, kind: str, fmt: str) -> None:
    name = _stem(kind, fmt)
    built = corpus.cases[name]
    rows = _assert_rows_for_every_frame(batch, name, built)
    assert sorted(rows["stamp_ns"]) == sorted(built.color_stamps)
    if kind == "short_data_some":
        assert (rows["status"] == "led_not_found").sum() >= N_SHORT
    figures = _record(batch, name)["sync"]
    for role, topic in (("joint_states", JOINT_STATES), ("color", COLOR)):
        for defect, figure in (("dup", "duplicate_stamps"), ("back", "backward_stamps")):
            expected_nonzero = kind == f"{defect}_{role.split('_')[0]}_stamps"
            assert (figures[figure][role] > 0) == expected_nonzero, (topic, figure, figures[figure])


@pytest.mark.parametrize(
    ("kind", "fmt"), _params([(k, f) for k in USABLE_DEFECTS for f in DEFECT_FORMATS], XFAIL_RUN_PROBLEMS)
)
def test_a_usable_defect_is_named_in_the_recordings_problems(corpus, batch, kind: str, fmt: str) -> None:
    rec = _record(batch, _stem(kind, fmt))
    assert rec["ok"] is True, rec.get("error")
    assert any(re.search(DEFECTS[kind]().reason, p) for p in rec["problems"]), rec["problems"]


@pytest.mark.parametrize(("fmt", "fraction"), _params([(f, c) for f in FORMATS for c in TRUNCATIONS], XFAIL_TRUNCATION))
def test_a_truncated_recording_gives_its_readable_part_and_says_what_was_lost(
    corpus, batch, fmt: str, fraction: float
) -> None:
    name = _stem(f"cut{int(fraction * 100)}", fmt)
    built = corpus.cases[name]
    rec = _record(batch, name)
    if not built.usable:
        # nothing usable before the cut: the one line must still say the file is damaged, not just what is missing
        _assert_failed_with_one_line(batch, name, built.path, r"truncat|damaged")
        return
    rows = _assert_rows_for_every_frame(batch, name, built)
    assert rec["truncated"] is True
    cut_lines = [p for p in rec["problems"] if "truncated" in p and "the rest is lost" in p]
    assert len(cut_lines) == 1, rec["problems"]  # one storage file, one cut
    assert set(rows["stamp_ns"]) <= set(built.color_stamps)
    assert len(rows) == built.frames


@pytest.mark.parametrize("fmt", FLIP_FORMATS)
def test_bytes_flipped_in_a_compressed_chunk_lose_that_chunk_and_say_so(corpus, batch, fmt: str) -> None:
    name = _stem("flipped", fmt)
    built = corpus.cases[name]
    rows = _assert_rows_for_every_frame(batch, name, built)
    rec = _record(batch, name)
    assert set(rows["stamp_ns"]) <= set(built.color_stamps)
    if fmt == "bag":
        # lz4 frames in ROS 1 bags carry no checksum: the damage may decode to wrong pixels unnoticed
        assert built.frames - built.lost_frames <= len(rows) <= built.frames
        return
    assert rec["truncated"] is True
    damaged = [p for p in rec["problems"] if "is damaged" in p and "messages are lost" in p]
    assert len(damaged) == 1 and f"chunk at byte {built.lost_chunk_offset} " in damaged[0], rec["problems"]
    assert len(rows) == built.frames - built.lost_frames


# -- inspect -------------------------------------------------------------------------------------------------------
def _inspect(capsys: pytest.CaptureFixture[str], path: Path) -> tuple[int, str, str]:
    """`armpipe inspect --json PATH` through the CLI's entry point, in this process."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", ["armpipe", "inspect", "--json", "--params", str(PARAMS), str(path)])
        with pytest.raises(SystemExit) as exit_info:
            cli.main()
    out, err = capsys.readouterr()
    return int(exit_info.value.code or 0), out, err


@pytest.mark.parametrize("name", _params(NOT_RECORDINGS, XFAIL_NOT_RECORDINGS))
def test_inspect_of_a_file_that_is_not_a_recording_exits_2_with_one_line(corpus, capsys, name: str) -> None:
    path = corpus.cases[name].path
    code, out, err = _inspect(capsys, path)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"armpipe: error: {path}"), err
    assert re.search(NOT_RECORDINGS[name][1], lines[0]), lines[0]


@pytest.mark.parametrize(("kind", "fmt"), _params([(k, f) for k in DEFECTS for f in DEFECT_FORMATS], XFAIL_INSPECT))
def test_inspect_names_the_defect(corpus, capsys, kind: str, fmt: str) -> None:
    code, out, err = _inspect(capsys, corpus.cases[_stem(kind, fmt)].path)
    assert code == 0 and err == "", err
    problems = json.loads(out)["problems"]
    assert any(re.search(DEFECTS[kind]().inspect, p) for p in problems), problems


@pytest.mark.parametrize("kind", [*(f"cut{int(f * 100)}" for f in TRUNCATIONS), "flipped"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_inspect_of_damage_says_truncated_and_what_was_lost(corpus, capsys, kind: str, fmt: str) -> None:
    if kind == "flipped" and fmt not in FLIP_FORMATS:
        pytest.skip("no compressed chunks in rosbag2 sqlite3")
    built = corpus.cases[_stem(kind, fmt)]
    code, out, err = _inspect(capsys, built.path)
    if code != 0:  # nothing readable: one line that says the file is damaged
        assert code == 2 and len(err.strip().splitlines()) == 1 and re.search(r"truncat|damaged", err), err
        return
    report = json.loads(out)
    if kind == "flipped" and fmt == "bag":
        # lz4 frames in a ROS 1 bag carry no checksum (see the run test): the flip may go unnoticed, but the
        # index is intact, so every color frame is listed, and damage that is found is said
        color = next(topic for topic in report["topics"] if topic["name"] == COLOR)
        assert color["count"] == built.frames, report["topics"]
        damaged = [p for p in report["problems"] if "is damaged" in p]
        assert report["truncated"] is bool(damaged), report["problems"]
        return
    assert report["truncated"] is True
    assert any("the rest is lost" in p or "messages are lost" in p for p in report["problems"]), report["problems"]


@pytest.mark.parametrize("name", ["empty_mcap", "cut50_mcap"])
def test_inspect_as_a_subprocess_agrees_with_the_entry_point(corpus, capsys, name: str) -> None:
    path = corpus.cases[name].path
    res = subprocess.run(
        [*ARMPIPE, "inspect", "--json", "--params", str(PARAMS), str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "Traceback" not in res.stderr
    assert (res.returncode, res.stdout, res.stderr) == _inspect(capsys, path)


def test_the_corpus_damages_what_it_claims(corpus) -> None:
    """The builders' own check: flipped MCAP chunks hold color frames, and cuts leave some readable."""
    assert len(corpus.cases[_stem("nan_some", "mcap")].color_stamps) == DEFECT_FRAMES
    for fmt in FLIP_FORMATS:
        assert corpus.cases[_stem("flipped", fmt)].lost_frames > 0, fmt
    for fmt in FORMATS:
        assert corpus.cases[_stem("cut90", fmt)].frames > corpus.cases[_stem("cut10", fmt)].frames > 0
    chunks = mcap_chunks(storage_file(corpus.cases[_stem("no_camera_info", "mcap")].path))
    assert len(chunks) > 5
