"""Train params small enough for a test to train in seconds (2 epochs, 16-unit nets, no refinement)."""

from __future__ import annotations

from pathlib import Path

from pipeline.params import Params, params_from_dict

ROOT = Path(__file__).resolve().parents[1]
QUICK = {
    "epochs": 2,
    "ik_epochs": 2,
    "hidden": [16],
    "ik_hidden": [16],
    "synth_samples": 0,
    "batch_size": 64,
    "ik_refine_steps": 0,
}


def quick_params(**train) -> Params:
    """The project's defaults with QUICK (and ``train``'s overrides) as the train section."""
    return params_from_dict({"train": {**QUICK, **train}}, base_dir=ROOT)
