"""The dataset QA report: content equals the inputs, degrades gracefully, is deterministic, escaped, renders."""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest

from pipeline.kinematics import forward_pose
from pipeline.report import (
    CONTACT_SHEET_PER_STATUS,
    NOT_AVAILABLE,
    SECTIONS,
    build_report,
    crop_from_image,
    select_contact_sheet_frames,
    write_report,
)
from pipeline.robot import load_robot
from pipeline.schema import STATUSES, load_schema

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
TOPICS = (
    ("/left_arm/joint_states", "sensor_msgs/msg/JointState", 100.0),
    ("/camera/color/image_raw", "sensor_msgs/msg/Image", 30.0),
    ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", 30.0),
    ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", 30.0),
    ("/camera/deprojection_position", "geometry_msgs/msg/PointStamped", 30.0),
)


# ------------------------------------------------------------------------------------------------
# realistic fakes


def fake_samples(
    recordings: dict[str, int], seed: int = 0, frozen_joint_6: bool = False, allow_rmse: float = 0.025
) -> pd.DataFrame:
    """samples.parquet-like rows: smooth joint motion, real FK, noisy camera positions, statuses by precedence."""
    rng = np.random.default_rng(seed)
    robot = load_robot(ROOT / "robots" / "hex7bot_left.yaml")
    parts = []
    for rec_index, (name, frames) in enumerate(recordings.items()):
        t = np.arange(frames) / 30.0
        phases = rng.uniform(0, 2 * np.pi, 6)
        joints = 0.6 * np.sin(0.2 * t[:, None] * (1 + np.arange(6)) / 3 + phases)
        if frozen_joint_6:
            joints[:, 5] = 1e-19 * rng.standard_normal(frames)
        pose = forward_pose(robot, joints)
        led_found = rng.random(frames) > 0.08
        depth_ok = rng.random(frames) > 0.05
        joint_ok = rng.random(frames) > 0.03
        error = rng.gamma(2.0, 0.006, (frames, 1)) * rng.standard_normal((frames, 3))
        camera = pose[:, :3] + error
        camera[rng.random(frames) < 0.02, 0] += 1.0  # depth spikes: camera x far beyond the arm's reach
        rmse = np.sqrt((error**2).sum(axis=1) / 3.0)
        x_ok = camera[:, 0] <= 1.0
        status = np.full(frames, "accepted", dtype=object)
        status[rmse > allow_rmse] = "rmse_above_gate"
        status[~x_ok] = "x_out_of_range"
        status[~joint_ok] = "no_joint_state"
        status[~depth_ok] = "depth_invalid"
        status[~led_found] = "led_not_found"
        has_camera = led_found & depth_ok
        has_fk = joint_ok
        nan = np.full(frames, np.nan)
        trajectory = (t // 1.5).astype(np.int64)
        frame = pd.DataFrame(
            {
                "recording": name,
                "frame_index": np.arange(frames, dtype=np.int32),
                "stamp_ns": (1_700_000_000 * 10**9 + rec_index * 10**12 + (t * 1e9)).astype(np.int64),
                "log_time_ns": (1_700_000_000 * 10**9 + rec_index * 10**12 + (t * 1e9) + 3e7).astype(np.int64),
                "status": status,
            }
        )
        for k in range(6):
            frame[f"joint_{k + 1}"] = np.where(has_fk, joints[:, k], nan)
        for k, axis in enumerate(("x", "y", "z", "roll", "pitch", "yaw")):
            frame[f"end_effector_{axis}"] = np.where(has_fk, pose[:, k], nan)
        frame["led_u"] = np.where(led_found, rng.uniform(100, 540, frames), nan)
        frame["led_v"] = np.where(led_found, rng.uniform(80, 400, frames), nan)
        frame["led_confidence"] = np.where(led_found, rng.uniform(0.55, 1.0, frames), rng.uniform(0.0, 0.5, frames))
        frame["depth_m"] = np.where(has_camera, rng.uniform(0.4, 1.2, frames), nan)
        frame["depth_valid_fraction"] = np.where(led_found, rng.uniform(0.0, 1.0, frames), nan)
        frame["depth_stamp_ns"] = pd.array(np.where(depth_ok, frame["stamp_ns"], 0), dtype="Int64")
        for k, axis in enumerate("xyz"):
            frame[f"depth_3D_{axis}"] = np.where(has_camera, camera[:, k], nan)
        frame["rmse"] = np.where(has_camera & has_fk, rmse, nan)
        frame["joint_gap_s"] = np.where(joint_ok, 0.005, 0.3)
        frame["online_distance_m"] = np.where(has_camera, np.abs(rng.normal(0.004, 0.003, frames)), nan)
        frame["trajectory_id"] = trajectory
        parts.append(frame)
    samples = pd.concat(parts, ignore_index=True)
    accepted = samples["status"] == "accepted"
    trajectory_number = samples.groupby(["recording", "trajectory_id"], sort=True).ngroup()
    bucket = trajectory_number % 10
    split = np.where(bucket < 8, "train", np.where(bucket < 9, "val", "test")).astype(object)
    samples["split"] = np.where(accepted, split, None)
    return samples[load_schema("samples").names]


def fake_summary(samples: pd.DataFrame, failed: dict[str, str] | None = None) -> dict[str, Any]:
    rng = np.random.default_rng(1)
    recordings: dict[str, Any] = {}
    for name, group in samples.groupby("recording", sort=True):
        frames = len(group)
        latency = {}
        for topic, _, _ in TOPICS[:3]:
            values = rng.gamma(4.0, 8.0, 500)
            counts, edges = np.histogram(values, bins=30)
            latency[topic] = {
                "median": float(np.median(values)),
                "p95": float(np.percentile(values, 95)),
                "max": float(values.max()),
                "hist": {"edges": edges.tolist(), "counts": counts.tolist()},
            }
        recordings[str(name)] = {
            "path": f"/data/lab/{name}.mcap",
            "format": "mcap",
            "ok": True,
            "error": None,
            "inventory": {
                "duration_s": frames / 30.0,
                "size_bytes": frames * 1_400_000,
                "topics": [
                    {"name": n, "type": ty, "count": int(frames * hz / 30), "median_rate_hz": hz}
                    for n, ty, hz in TOPICS
                ],
            },
            "frames": frames,
            "counts": {s: int((group["status"] == s).sum()) for s in STATUSES},
            "sync": {
                "latency_ms": latency,
                "depth_paired": frames - 3,
                "depth_missing": 3,
                "joint_gaps": 1,
                "duplicate_stamps": 0,
                "backward_stamps": 0,
            },
            "detection": {"found_rate": 0.9, "confidence_median": 0.8},
            "online_vs_offline_mm": {"n": frames, "median": 4.0, "p95": 9.0, "max": 20.0},
            "rmse_mm": {"median": 8.0, "p95": 20.0},
            "problems": [],
        }
    for name, error in (failed or {}).items():
        recordings[name] = {
            "path": f"/data/lab/{name}.bag",
            "format": "bag",
            "ok": False,
            "error": error,
            "problems": [],
        }
    counts = samples["status"].value_counts()
    return {
        "armpipe_version": "0.1.0",
        "params": {"gate": {"allow_rmse": 0.025, "x_range": 1.0}, "detect": {"min_confidence": 0.5}},
        "recordings": recordings,
        "totals": {
            "recordings": len(recordings),
            "failed": len(failed or {}),
            "frames": len(samples),
            "counts": {s: int(counts.get(s, 0)) for s in STATUSES},
        },
        "split_balance": {},
        "metrics": None,
        "problems": [],
    }


def fake_crops(samples: pd.DataFrame, keys: list[tuple[str, int]], seed: int = 0) -> dict[tuple[str, int], np.ndarray]:
    rng = np.random.default_rng(seed)
    by_key = samples.set_index(["recording", "frame_index"])
    crops = {}
    yy, xx = np.mgrid[0:48, 0:48]
    for key in keys:
        crop = rng.integers(10, 60, (48, 48, 3)).astype(np.float64)
        if np.isfinite(by_key.loc[key, "led_u"]):
            r2 = (yy - 24) ** 2 + (xx - 24) ** 2
            crop[..., 0] += 200 * np.exp(-r2 / 18.0)
            crop += (255 * np.exp(-r2 / 4.0))[..., None]
        crops[key] = np.clip(crop, 0, 255).astype(np.uint8)
    return crops


@pytest.fixture(scope="module")
def dataset() -> tuple[pd.DataFrame, dict[str, Any], dict[tuple[str, int], np.ndarray]]:
    samples = fake_samples({"session_a": 900, "session_b": 600, "session_c": 300}, frozen_joint_6=True)
    summary = fake_summary(samples, failed={"session_broken": "session_broken.bag: Bag index looks damaged"})
    summary["recordings"]["session_a"]["problems"] = ["/camera/color/image_raw: 2 frames with backward stamps"]
    summary["problems"] = ["split val has 2 trajectories only"]
    crops = fake_crops(samples, select_contact_sheet_frames(samples, per_status=6))
    return samples, summary, crops


@pytest.fixture(scope="module")
def full_page(dataset, model_figure) -> str:
    samples, summary, crops = dataset
    return build_report(samples, summary, crops, METRICS, [model_figure])


@pytest.fixture(scope="module")
def model_figure(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("eval") / "fk_error_histogram.png"
    image = np.full((120, 200, 3), 255, np.uint8)
    cv2.rectangle(image, (20, 20), (180, 100), (40, 90, 200), -1)
    cv2.imwrite(str(path), image)
    return path


METRICS = {
    "fk": {"position_mm": {"median": 2.1, "p95": 6.3}, "orientation_deg": {"median": 0.4}},
    "ik": {"joint_rad": {"median": 0.01}},
    "epochs": 180,
}


class _Cells(HTMLParser):
    """Collects text by id and the status-table cells keyed by (recording, status)."""

    def __init__(self) -> None:
        super().__init__()
        self.by_id: dict[str, str] = {}
        self.status_cells: dict[tuple[str, str], int] = {}
        self.headings: list[str] = []
        self.img_classes: list[str] = []
        self._id: str | None = None
        self._recording: str | None = None
        self._status: str | None = None
        self._heading = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if a.get("id"):
            self._id = a["id"]
        if tag == "tr":
            self._recording = a.get("data-recording") or ("TOTAL" if a.get("class") == "total" else None)
        if tag == "td":
            self._status = a.get("data-status")
        if tag == "h2":
            self._heading = True
            self.headings.append("")
        if tag == "img":
            self.img_classes.append(a.get("class") or "")

    def handle_endtag(self, tag: str) -> None:
        if tag == "td":
            self._status = None
        if tag == "h2":
            self._heading = False

    def handle_data(self, data: str) -> None:
        if self._id is not None and data.strip():
            self.by_id.setdefault(self._id, data.strip())
        if self._status and self._recording:
            self.status_cells[(self._recording, self._status)] = int(data)
        if self._heading:
            self.headings[-1] += data


def parse(page: str) -> _Cells:
    cells = _Cells()
    cells.feed(page)
    return cells


# ------------------------------------------------------------------------------------------------
# content


def test_report_has_every_section_heading_in_order(full_page) -> None:
    headings = parse(full_page).headings
    assert headings == [f"{i + 1}. {title}" for i, (_, title) in enumerate(SECTIONS)]


def test_status_counts_shown_equal_the_samples_counts(dataset, full_page) -> None:
    samples, _, _ = dataset
    cells = parse(full_page)
    for (recording, status), count in samples.groupby(["recording", "status"]).size().items():
        assert cells.status_cells[(recording, status)] == count
    for status in STATUSES:
        assert cells.status_cells[("TOTAL", status)] == int((samples["status"] == status).sum())
        assert cells.status_cells[("session_broken", status)] == 0
    assert cells.status_cells[("TOTAL", "total")] == len(samples)
    accepted = int((samples["status"] == "accepted").sum())
    assert cells.by_id["total-frames"] == str(len(samples))
    assert cells.by_id["total-accepted"].startswith(f"{accepted} (")
    assert cells.by_id["total-recordings"] == "4"
    assert cells.by_id["total-failed"] == "1"


def test_frozen_joint_failed_recording_and_every_problem_make_the_verdict_need_attention(full_page) -> None:
    page = full_page
    assert "NEEDS ATTENTION" in page
    assert "WARNING: (near-)constant" in page
    assert "joint_6 is (near-)constant" in page
    assert "session_broken</b> failed: session_broken.bag: Bag index looks damaged" in page
    assert "2 frames with backward stamps" in page
    assert "split val has 2 trajectories only" in page
    # failed recording + per-recording problem + dataset problem + constant joint
    assert parse(page).by_id["total-problems"] == "4"


def test_clean_dataset_gets_the_ok_badge() -> None:
    samples = fake_samples({"clean_1": 400, "clean_2": 400}, seed=3)
    page = build_report(samples, fake_summary(samples))
    assert '<span class="badge ok">OK</span>' in page
    assert "NEEDS ATTENTION" not in page
    assert parse(page).by_id["total-problems"] == "0"


def test_summary_counts_that_disagree_with_samples_are_a_problem() -> None:
    samples = fake_samples({"rec": 300}, seed=4)
    summary = fake_summary(samples)
    summary["recordings"]["rec"]["counts"]["accepted"] += 5
    page = build_report(samples[["recording", "frame_index", "status"]], summary)
    assert "rec: summary counts differ from samples.parquet (accepted" in page
    assert "NEEDS ATTENTION" in page


def test_figure_count_matches_the_sections_that_have_data(dataset, full_page) -> None:
    _, _, crops = dataset
    page = full_page
    classes = parse(page).img_classes
    # status bars, rmse, workspace, joints, latency, detection, online, one evaluation figure
    assert classes.count("figure") == 8
    assert classes.count("crop") == len(crops)
    assert 'data-figures="8"' in page
    assert "position_mm.median" in page and "fk_error_histogram.png" in page


def test_contact_sheet_crops_are_captioned_and_marked(dataset, full_page) -> None:
    samples, _, crops = dataset
    page = full_page
    (recording, frame) = next(k for k in crops if k[0] == "session_b")
    row = samples[(samples["recording"] == recording) & (samples["frame_index"] == frame)].iloc[0]
    assert f"{recording} · frame {frame}<br><b>{row['status']}</b>" in page
    # the embedded crop of a detected LED carries the cyan cross at its centre, an undetected one has none
    tiles = re.findall(
        r'<img class="crop" alt="([^"]+)" width="\d+" height="\d+" src="data:image/png;base64,([^"]+)"', page
    )
    assert len(tiles) == len(crops)
    by_key = samples.set_index(["recording", "frame_index"])
    for alt, encoded in tiles:
        rec, _, number = alt.rpartition(" frame ")
        image = cv2.imdecode(np.frombuffer(base64.b64decode(encoded), np.uint8), cv2.IMREAD_COLOR)
        cyan = (image[:, :, 0] == 255) & (image[:, :, 1] == 255) & (image[:, :, 2] == 0)
        assert cyan.any() == bool(np.isfinite(by_key.loc[(rec, int(number)), "led_u"]))


def test_contact_sheet_shows_a_bounded_spread_sample_when_given_many_crops() -> None:
    samples = fake_samples({"one": 400, "two": 400}, seed=9)
    thin = samples[["recording", "frame_index", "status", "led_u", "rmse"]]
    every = {
        key: np.zeros((48, 48, 3), np.uint8) for key in zip(samples["recording"], samples["frame_index"], strict=True)
    }
    page = build_report(thin, {}, every)
    accepted = int((samples["status"] == "accepted").sum())
    assert f"({CONTACT_SHEET_PER_STATUS} of {accepted} crops)" in page
    assert page.count('<img class="crop"') == sum(
        min(CONTACT_SHEET_PER_STATUS, int((samples["status"] == s).sum())) for s in STATUSES
    )
    # keys may come with numpy types; they are matched all the same
    numpy_keys = {(np.str_(r), np.int64(f)): v for (r, f), v in list(every.items())[:3]}
    assert build_report(thin, {}, numpy_keys).count('<img class="crop"') == 3


def test_report_degrades_gracefully_when_inputs_are_missing() -> None:
    samples = fake_samples({"only": 120}, seed=5)
    thin = samples[["recording", "frame_index", "status"]]
    for page in (
        build_report(samples, {}),
        build_report(thin, {"recordings": {"only": {"ok": True}}}),
        build_report(pd.DataFrame(), None),
        build_report(samples, {"recordings": {"only": {"sync": {"latency_ms": {"/t": {"hist": {"edges": [1]}}}}}}}),
    ):
        assert [h.split(". ", 1)[1] for h in parse(page).headings] == [t for _, t in SECTIONS]
        assert NOT_AVAILABLE in page
    bare = build_report(pd.DataFrame(), None)
    assert "NEEDS ATTENTION" in bare and "qa/summary.json is not available" in bare
    assert "Model metrics (no model trained): not available" in bare
    assert "Image crops: not available" in bare
    from_summary = build_report(pd.DataFrame(), {"metrics": {"fk": {"rmse_mm": 1.5}}}, model_figures=[Path("gone.png")])
    assert "fk.rmse_mm" in from_summary and "Evaluation figure gone.png: not available" in from_summary


def test_two_builds_of_the_same_inputs_are_byte_identical(dataset, model_figure, full_page, tmp_path) -> None:
    samples, summary, crops = dataset
    written = write_report(tmp_path / "qa" / "report.html", samples, summary, crops, METRICS, [model_figure])
    assert written.read_bytes() == full_page.encode("utf-8")
    assert sorted(p.name for p in written.parent.iterdir()) == ["report.html"]  # no temp files left


def test_a_recording_named_script_is_escaped() -> None:
    evil = "<script>alert(1)</script>"
    samples = fake_samples({evil: 200, "ok$rec$": 100}, seed=6)
    summary = fake_summary(samples)
    summary["recordings"][evil]["problems"] = ['<img src=x onerror="alert(2)">']
    summary["recordings"][evil]["inventory"]["topics"][0]["name"] = "</table><b>"
    crops = fake_crops(samples, select_contact_sheet_frames(samples, per_status=2))
    page = build_report(samples, summary, crops)
    scripts = re.findall(r"<script>(.*?)</script>", page, flags=re.S)
    assert len(scripts) == 1 and "alert" not in scripts[0]
    assert "onerror=" not in page.replace("onerror=&quot;", "")
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&lt;/table&gt;&lt;b&gt;" in page
    assert parse(page).status_cells[(evil, "total")] == 200


def test_report_loads_nothing_from_outside() -> None:
    samples = fake_samples({"rec": 100}, seed=7)
    page = build_report(samples, fake_summary(samples))
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", page, flags=re.I)
    assert "<link" not in page and "url(" not in page and "@import" not in page
    assert "default-src 'none'" in page


# ------------------------------------------------------------------------------------------------
# contact-sheet helpers


def test_contact_sheet_selection_is_deterministic_spread_and_ignores_row_order() -> None:
    samples = fake_samples({"long": 2000, "short": 100}, seed=8)
    picked = select_contact_sheet_frames(samples, per_status=8, seed=0)
    assert picked == select_contact_sheet_frames(samples.sample(frac=1.0, random_state=1), per_status=8, seed=0)
    assert picked != select_contact_sheet_frames(samples, per_status=8, seed=1)
    status = samples.set_index(["recording", "frame_index"])["status"]
    for s in STATUSES:
        mine = [k for k in picked if status[k] == s]
        available = int((samples["status"] == s).sum())
        assert len(mine) == min(8, available)
        if (samples[samples["status"] == s]["recording"] == "short").sum() >= 4:
            assert sum(k[0] == "short" for k in mine) == 4  # round-robin: half from the short recording
    assert [status[k] for k in picked] == sorted((status[k] for k in picked), key=STATUSES.index)
    assert select_contact_sheet_frames(samples.iloc[:0]) == []


def test_crop_from_image_centres_the_led_and_pads_outside_the_image() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    image[100, 200] = (255, 0, 0)
    image[2, 637] = (0, 255, 0)
    assert tuple(crop_from_image(image, 200.2, 99.8)[24, 24]) == (255, 0, 0)
    corner = crop_from_image(image, 637.0, 2.0, size_px=48)
    assert corner.shape == (48, 48, 3) and tuple(corner[24, 24]) == (0, 255, 0)
    assert not corner[:20].any() and not corner[:, 28:].any()  # outside the image: black
    gray = np.full((480, 640), 7, np.uint8)
    assert crop_from_image(gray, np.nan, np.nan).shape == (48, 48, 3)


# ------------------------------------------------------------------------------------------------
# real browser


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess[str]:
    command = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",
        *args,
    ]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium: run scripts/install_chromium.sh")
def test_report_renders_in_headless_chromium_with_every_figure(dataset, full_page, tmp_path) -> None:
    _, _, crops = dataset
    report = tmp_path / "qa" / "report.html"
    report.parent.mkdir()
    report.write_text(full_page, encoding="utf-8")
    expected_images = full_page.count("<img ")
    url = report.as_uri()

    dom = _chromium(["--enable-logging=stderr", "--v=0", "--dump-dom", url], tmp_path / "profile-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    for _, title in SECTIONS:
        assert f". {title}</h2>" in dom.stdout
    assert dom.stdout.count("<img ") == expected_images == 8 + len(crops)
    body = re.search(r"<body[^>]*>", dom.stdout).group(0)
    assert f'data-images-total="{expected_images}"' in body
    assert f'data-images-loaded="{expected_images}"' in body  # every image decoded (naturalWidth > 0)
    console = [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not console, console
    assert "Content Security Policy" not in dom.stderr

    shot = tmp_path / "report.png"
    screen = _chromium([f"--screenshot={shot}", "--window-size=1280,4000", url], tmp_path / "profile-shot")
    assert screen.returncode == 0 and shot.exists(), screen.stderr[-2000:]
    image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert image.shape[:2] == (4000, 1280)
    not_white = (image < 235).any(axis=2)
    assert not_white.mean() > 0.03  # text, tables and figures, not a blank page
    assert image.std() > 20
    keep = os.environ.get("ARMPIPE_REPORT_SCREENSHOT")  # to look at the page: copy the screenshot there
    if keep:
        shutil.copy(shot, keep)
