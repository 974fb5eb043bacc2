"""Rewrite dvc.yaml's stages (the plots section is kept): each stage's cmd, params and outs as listed here, and
its code deps from the import closure of its entry point (tests/dvc_deps.py). Run from the repository root:
``.venv/bin/python scripts/dvc_yaml.py`` after adding a module to a stage; a test fails when dvc.yaml lacks one."""

import sys
from pathlib import Path

sys.path.insert(0, "tests")
import dvc_deps as d


def code(stage):
    files = d.stage_code_deps(stage)
    groups = ["pipeline/readers/", "pipeline/report/"]
    out = [f for f in files if not any(f.startswith(g) for g in groups)]
    for g in groups:
        if any(f.startswith(g) for f in files):
            out.append(g.rstrip("/"))
            if g == "pipeline/report/":
                out.append("pipeline/templates")
    return sorted(out)


stages = {
    "ingest": dict(
        cmd="armpipe ingest --params params.yaml --out data/ingest",
        deps=["recordings"],
        params=[
            "recordings",
            "robot",
            "topics",
            "detect",
            # with the robot: the LED tracker's FK hint (pipeline.vision.projection; camera.source is locate's)
            "camera.world_frame",
            "camera.optical_frame",
            "camera.world_to_camera_link",
            "sync.depth_tolerance_s",
            "sync.pairing_window_s",
        ],
        outs=["data/ingest"],
    ),
    "sync": dict(
        cmd="armpipe sync --ingest data/ingest --params params.yaml --out data/sync",
        deps=["data/ingest"],
        params=["sync"],
        outs=["data/sync"],
    ),
    "locate": dict(
        cmd="armpipe locate --ingest data/ingest --params params.yaml --out data/locate",
        deps=["data/ingest"],
        params=["depth", "camera", "detect"],
        outs=["data/locate"],
    ),
    "calibrate": dict(
        cmd="armpipe calibrate --ingest data/ingest --sync data/sync --locate data/locate --params params.yaml"
        " --out data",
        deps=["data/ingest", "data/sync", "data/locate"],
        params=["calibrate", "camera", "sync", "gate.model", "gate.x_range", "split", "robot"],
        outs=["data/calibration"],
    ),
    "gate": dict(
        cmd="armpipe gate --ingest data/ingest --sync data/sync --locate data/locate --calibration data/calibration"
        " --params params.yaml --out data/gated.parquet",
        deps=["data/ingest", "data/sync", "data/locate", "data/calibration"],
        params=["robot", "gate", "camera", "sync", "topics", "calibrate.enabled"],
        outs=["data/gated.parquet", "data/gate_summary.json"],
    ),
    "split": dict(
        cmd="armpipe split --samples data/gated.parquet --params params.yaml --out data",
        deps=["data/gated.parquet"],
        params=["split"],
        outs=["data/samples.parquet", "data/splits"],
    ),
    "train": dict(
        cmd="armpipe train --splits data/splits --params params.yaml --out models",
        deps=["data/splits", "data/calibration"],  # fk labels with gate.model calibrated: the run's arm
        params=["train", "robot", "gate.model"],
        outs=["models"],
    ),
    "evaluate": dict(
        cmd="armpipe evaluate --models models --splits data/splits --params params.yaml --out data/eval",
        deps=["models", "data/splits", "data/calibration", "data/samples.parquet"],
        params=["robot", "train", "gate.model"],
        outs=["data/eval/figures", ("data/eval/plots", "plot data; how to draw it is the top-level plots: below")],
        metrics=[
            ("data/eval/headline.json", "the short line: accepted share, median RMSE, FK/IK medians"),
            ("data/eval/metrics.json", ""),
        ],
    ),
    "report": dict(
        cmd="armpipe report --data data --params params.yaml --out qa --metrics data/eval/metrics.json",
        deps=[
            "data/ingest",
            "data/gate_summary.json",
            "data/calibration",
            "data/samples.parquet",
            "data/eval/metrics.json",
        ],
        params=["topics", "camera", "sync", "gate", "split", "detect", "depth", "robot", "qa", "calibrate.enabled"],
        outs=["qa"],
    ),
}
lines = [
    "# armpipe as DVC stages: `dvc repro` rebuilds exactly what changed (see docs/dvc.md).",
    "# Stage outputs live under data/, trained models under models/, QA under qa/.",
    "# Each stage's code deps are the import closure of its entry point (scripts/dvc_yaml.py writes them from",
    "# tests/dvc_deps.py; a test fails when one is missing here), plus schemas/ and the robot files.",
    "stages:",
]
for name, st in stages.items():
    lines.append(f"  {name}:")
    lines.append(f"    cmd: {st['cmd']}")
    lines.append("    deps:")
    for dep in st["deps"] + ["schemas", "robots"] + code(name):
        lines.append(f"      - {dep}")
    lines.append("    params:")
    for p in st["params"]:
        lines.append(f"      - {p}")
    lines.append("    outs:")
    for o in st["outs"]:
        if isinstance(o, tuple):  # not cached, with a comment
            lines += [f"      - {o[0]}:  # {o[1]}", "          cache: false"]
        else:
            lines.append(f"      - {o}")
    for key in ("metrics", "plots"):
        if key in st:
            lines.append(f"    {key}:")
            for m in st[key]:
                name, note = m if isinstance(m, tuple) else (m, "")
                lines += [f"      - {name}:" + (f"  # {note}" if note else ""), "          cache: false"]
text = Path("dvc.yaml").read_text()
i = text.index("\n# Plot definitions") if "\n# Plot definitions" in text else text.index("\nplots:")
Path("dvc.yaml").write_text("\n".join(lines) + "\n" + text[i:])
