"""dvc.yaml's plots: bars for histograms, fitted scatter axes, nothing against "step", rendered offline by
`dvc plots show --html-template plot_templates/offline.html`; the evaluate stage's plot data and headline metrics."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.learning.evaluate import headline_metrics, histogram_edges, histogram_table

ROOT = Path(__file__).resolve().parent.parent
DVC = ROOT / ".venv" / "bin" / "dvc"
CHROMIUM = Path("/usr/bin/chromium")


def _plots() -> list[dict]:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["plots"]


def test_every_plot_uses_a_shipped_template_and_no_stage_declares_per_step_plots() -> None:
    config = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))
    for stage, spec in config["stages"].items():
        assert "plots" not in spec, f"stage {stage}: its plot files would be drawn as lines against step"
    for entry in _plots():
        ((name, props),) = entry.items()
        template = ROOT / props["template"]
        assert template.is_file(), name
        content = json.loads(template.read_text(encoding="utf-8"))
        assert "<DVC_METRIC_DATA>" in json.dumps(content)
        if "hist" in next(iter(props["y"])):
            assert content["mark"]["type"] == "bar" and content["encoding"]["x"]["bin"] == {"binned": True}
        else:
            assert content["encoding"]["x"]["scale"]["zero"] is False
            assert content["encoding"]["y"]["scale"]["zero"] is False
        assert props.get("x") not in (None, "step")


def test_histogram_bins_cover_the_data_and_pile_the_tail_into_the_last_bin() -> None:
    rng = np.random.default_rng(0)
    fk, ik = rng.gamma(2.0, 0.8, 2000), rng.gamma(2.0, 1.5, 2000)
    ik[:5] = 500.0  # a few wild values must not stretch the axis
    table = histogram_table("error_mm", {"fk_position": fk, "ik_position": ik})
    top = table["bin_end"].iloc[-1]
    assert np.percentile(ik, 99) <= top <= 2.0 * np.percentile(ik, 99)
    assert table["fk_position"].sum() == fk.size and table["ik_position"].sum() == ik.size
    assert table["ik_position"].iloc[-1] >= 5
    assert (table["bin_end"] - table["error_mm"]).round(12).nunique() == 1  # equal widths, starts and ends
    assert np.allclose(histogram_edges(np.zeros(3)), np.linspace(0, 1, 41))  # no spread: a unit axis


def test_headline_metrics_are_a_short_flat_line(tmp_path) -> None:
    splits = tmp_path / "splits"
    splits.mkdir()
    pd.DataFrame({"status": ["accepted"] * 3 + ["led_not_found"]}).to_parquet(tmp_path / "samples.parquet")
    for name, rmse in (("train", [0.010, 0.020]), ("test", [0.030])):
        pd.DataFrame({"rmse": rmse, "status": "accepted"}).to_parquet(splits / f"{name}.parquet")
    metrics = {
        "fk": {"test": {"rows": 1, "position_error_mm": {"median": 1.5}, "orientation_error_deg": {"median": 0.2}}},
        "ik": {"test": {"rows": 1, "fk_of_ik_position_error_mm": {"median": 2.5}}},
    }
    head = headline_metrics(metrics, splits)
    assert head == {
        "frames": 4,
        "accepted_share": 0.75,
        "accepted_frames": 3,
        "accepted_rmse_median_mm": pytest.approx(20.0),
        "model_split": "test",
        "fk_position_median_mm": 1.5,
        "fk_orientation_median_deg": 0.2,
        "ik_position_median_mm": 2.5,
        "ik_orientation_median_deg": None,
    }


def _fake_plot_data(root: Path) -> None:
    rng = np.random.default_rng(1)
    plots = root / "data" / "eval" / "plots"
    plots.mkdir(parents=True)
    fk, ik = rng.gamma(2.0, 0.8, 400), rng.gamma(2.0, 1.5, 400)
    histogram_table("error_mm", {"fk_position": fk, "ik_position": ik}).to_csv(
        plots / "position_error_hist_test.csv", index=False
    )
    histogram_table("error_deg", {"fk_orientation": fk / 5, "ik_orientation": ik / 3}).to_csv(
        plots / "orientation_error_hist_test.csv", index=False
    )
    true = rng.uniform(0.2, 0.26, (400, 3))
    table = {"row": np.arange(400)}
    for k, axis in enumerate("xyz"):
        table[f"true_{axis}_m"] = true[:, k]
        table[f"fk_{axis}_m"] = true[:, k] + rng.normal(0, 0.001, 400)
        table[f"fk_of_ik_{axis}_m"] = true[:, k] + rng.normal(0, 0.002, 400)
    pd.DataFrame(table).to_csv(plots / "pred_vs_true_test.csv", index=False)
    pd.DataFrame({"x_m": true[:, 0], "fk_position_error_mm": fk, "ik_position_error_mm": ik}).to_csv(
        plots / "workspace_error_test.csv", index=False
    )


@pytest.mark.browser
@pytest.mark.skipif(not (DVC.exists() and CHROMIUM.exists()), reason="needs .venv/bin/dvc and /usr/bin/chromium")
def test_dvc_plots_show_renders_every_plot_offline(tmp_path) -> None:
    work = tmp_path / "repo"
    work.mkdir()
    shutil.copytree(ROOT / "plot_templates", work / "plot_templates")
    (work / "dvc.yaml").write_text(yaml.safe_dump({"plots": _plots()}, sort_keys=False), encoding="utf-8")
    _fake_plot_data(work)
    run = lambda *args: subprocess.run(  # noqa: E731
        [str(DVC), *args], cwd=work, capture_output=True, text=True, timeout=300, check=False
    )
    assert run("init", "--no-scm", "-q").returncode == 0
    shown = run("plots", "show", "--html-template", "plot_templates/offline.html", "-o", "out")
    assert shown.returncode == 0, shown.stderr[-2000:]
    page = (work / "out" / "index.html").read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]+src=", page)  # nothing loaded: vega is inline
    assert page.count("vegaEmbed(") == len(_plots())
    # test-only: a probe that records what each view drew (the page has no CSP: appended as it is)
    probe = (Path(__file__).parent / "dvc_plots_probe.js").read_text(encoding="utf-8")
    head_end = page.rindex("</head>")
    (work / "out" / "index.html").write_text(
        page[:head_end] + f"<script>{probe}</script>\n" + page[head_end:], encoding="utf-8"
    )
    dom = subprocess.run(
        [
            str(CHROMIUM),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=10000",
            "--enable-logging=stderr",
            "--v=0",
            "--dump-dom",
            (work / "out" / "index.html").as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    # vega-embed replaced each placeholder with a drawn chart (a canvas per plot)
    assert dom.stdout.count("<canvas") == len(_plots())
    assert "Uncaught" not in dom.stderr
    drawn = json.loads(html.unescape(re.search(r'data-plots="([^"]*)"', dom.stdout).group(1)))
    assert sorted(drawn) == sorted(next(iter(p)) for p in _plots())
    colours = {}
    for name, plot in drawn.items():
        for series, fills in plot["series"].items():
            assert len(fills) == 1, (name, series, fills)  # one colour per series
            colours.setdefault("IK" if series.startswith("ik") or "_of_ik" in series else "FK", set()).add(fills[0])
        if plot["points"]:
            assert plot["edge"] >= 8, (name, plot["edge"])  # no point cut at the frame: 10 px of room
        else:  # bars stand on the frame's bottom (no room below a count of 0)
            assert abs(plot["bottom"] - plot["height"]) < 0.5, (name, plot["bottom"], plot["height"])
    assert colours == {"FK": {"#0072B2"}, "IK": {"#D55E00"}}  # one colour per model across every plot kind
