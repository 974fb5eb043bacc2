"""Rewrite dvc.yaml's stages (the plots section is kept): each stage's cmd, params and outs as listed here, and
its code deps from the import closure of its entry point (tests/dvc_deps.py). Run from the repository root:
``.venv/bin/python scripts/dvc_yaml.py`` after adding a module to a stage; a test fails when dvc.yaml lacks one.

The per-recording stages (ingest, sync, locate) are DVC ``foreach`` stages over archive.yaml's ``archive``
(written by ``armpipe dvc-stages`` from the recordings folder): one instance per recording, ``ingest@<rec>``.
Their params lists are pipeline.io.cache.STAGE_PARAMS, the same keys ``armpipe run``'s cache keys on."""

import sys
from pathlib import Path

sys.path.insert(0, "tests")
sys.path.insert(0, ".")
import dvc_deps as d

from pipeline.io.cache import STAGE_PARAMS

PER_RECORDING = {"ingest", "sync", "locate"}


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
        cmd="armpipe ingest '${item.path}' --params params.yaml --out data/ingest",
        deps=["${item.path}"],
        params=["robot", *STAGE_PARAMS["ingest"]],
        outs=["data/ingest/${item.name}"],
    ),
    "sync": dict(
        cmd="armpipe sync --ingest data/ingest --recording '${item.name}' --params params.yaml --out data/sync",
        deps=["data/ingest/${item.name}"],
        params=list(STAGE_PARAMS["sync"]),
        outs=["data/sync/${item.name}"],
    ),
    "locate": dict(
        cmd="armpipe locate --ingest data/ingest --recording '${item.name}' --params params.yaml --out data/locate",
        deps=["data/ingest/${item.name}"],
        params=list(STAGE_PARAMS["locate"]),
        outs=["data/locate/${item.name}"],
    ),
    "calibrate": dict(
        cmd="armpipe calibrate --ingest data/ingest --sync data/sync --locate data/locate --params params.yaml"
        " --out data",
        deps=["archive.yaml", "data/ingest", "data/sync", "data/locate"],
        params=[
            "calibrate",
            "camera",
            "sync",
            "gate.model",
            "gate.x_range",
            "split",
            "robot",
            "dwells.calibrate_weights",
            "dwells.min_frames",
            "dwells.outlier_sigmas",
        ],
        outs=["data/calibration"],
    ),
    "gate": dict(
        cmd="armpipe gate --ingest data/ingest --sync data/sync --locate data/locate --calibration data/calibration"
        " --params params.yaml --out data/gated.parquet",
        deps=["archive.yaml", "data/ingest", "data/sync", "data/locate", "data/calibration"],
        params=["robot", "gate", "camera", "sync", "topics", "calibrate.enabled"],
        outs=["data/gated.parquet", "data/gate_summary.json"],
    ),
    "split": dict(
        cmd="armpipe split --samples data/gated.parquet --params params.yaml --out data",
        deps=["data/gated.parquet"],
        params=["robot", "split", "dwells.min_frames", "dwells.max_spread_m", "dwells.outlier_sigmas"],
        outs=["data/samples.parquet", "data/splits", "data/dwells.parquet"],
    ),
    "train": dict(
        cmd="armpipe train --splits data/splits --params params.yaml --out models",
        # fk labels with gate.model calibrated: the run's arm; dwells.parquet is read only with dwells.train
        deps=["data/splits", "data/calibration", "data/dwells.parquet"],
        params=["train", "robot", "gate.model", "dwells.train"],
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
            "archive.yaml",  # the set of recordings (its folders under data/ are read)
            "data/ingest",
            "data/gate_summary.json",
            "data/calibration",
            "data/samples.parquet",
            "data/eval/metrics.json",
        ],
        params=[
            *("topics", "camera", "sync", "gate", "split", "detect", "depth", "robot", "qa", "calibrate.enabled"),
            *("dwells.min_frames", "dwells.max_spread_m", "dwells.outlier_sigmas"),  # its Dwells section
        ],
        outs=["qa"],
    ),
}
lines = [
    "# armpipe as DVC stages: `dvc repro` rebuilds exactly what changed (see docs/dvc.md and docs/archive.md).",
    "# Stage outputs live under data/, trained models under models/, QA under qa/.",
    "# Each stage's code deps are the import closure of its entry point (scripts/dvc_yaml.py writes them from",
    "# tests/dvc_deps.py; a test fails when one is missing here), plus schemas/ and the robot files.",
    "# ingest, sync and locate run once per recording (foreach over archive.yaml, which `armpipe dvc-stages`",
    "# writes from the recordings folder): adding a recording runs its own three and the batch-level stages.",
    "vars:",
    "  - archive.yaml",
    "stages:",
]
for name, st in stages.items():
    lines.append(f"  {name}:")
    pad = "    "
    if name in PER_RECORDING:
        lines += ["    foreach: ${archive}", "    do:"]
        pad = "      "
    lines.append(f"{pad}cmd: {st['cmd']}")
    lines.append(f"{pad}deps:")
    for dep in st["deps"] + ["schemas", "robots"] + code(name):
        lines.append(f"{pad}  - {dep}")
    lines.append(f"{pad}params:")
    for p in st["params"]:
        lines.append(f"{pad}  - {p}")
    lines.append(f"{pad}outs:")
    for o in st["outs"]:
        if isinstance(o, tuple):  # not cached, with a comment
            lines += [f"{pad}  - {o[0]}:  # {o[1]}", f"{pad}      cache: false"]
        else:
            lines.append(f"{pad}  - {o}")
    for key in ("metrics", "plots"):
        if key in st:
            lines.append(f"{pad}{key}:")
            for m in st[key]:
                mname, note = m if isinstance(m, tuple) else (m, "")
                lines += [f"{pad}  - {mname}:" + (f"  # {note}" if note else ""), f"{pad}      cache: false"]
text = Path("dvc.yaml").read_text()
i = text.index("\n# Plot definitions") if "\n# Plot definitions" in text else text.index("\nplots:")
Path("dvc.yaml").write_text("\n".join(lines) + "\n" + text[i:])
