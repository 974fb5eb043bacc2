"""The pipeline's stages, one module per DVC stage, each a plain function of its inputs and its own params
section: ingest -> sync -> locate -> gate (per recording) -> split (the batch); train, evaluate and report live
in pipeline.learning.train, pipeline.learning.evaluate and pipeline.report. pipeline.run.chain chains them.

Names are re-exported lazily, so importing one stage's module runs only that stage's code (dvc.yaml's deps
are each stage's import closure).
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "finish_recording": "recording",
    "apply_calibration": "gate",
    "calibrate_stage": "calibrate",
    "gate_stage": "gate",
    "ingest_stage": "ingest",
    "locate_stage": "locate",
    "optical2world": "locate",
    "result_from_stages": "recording",
    "split_stage": "split",
    "sync_stage": "sync",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'pipeline.stages' has no attribute {name!r}")
    return getattr(importlib.import_module(f"pipeline.stages.{_WHERE[name]}"), name)
