"""Each DVC stage runs only its own stage code: its code deps (tests/dvc_deps.py, what dvc.yaml lists) hold no
other stage's module, neither the in-memory chain (pipeline/stages/recording.py, pipeline/run/) nor the cluster
code, and training does not depend on the detector. So a change to one stage's code re-runs that stage and what
reads its outputs, never an earlier stage's work again."""

from __future__ import annotations

import pytest
from dvc_deps import ENTRY_POINTS, stage_code_deps

# the stage modules a DVC stage may run: its own pipeline/stages/<name>.py (train, evaluate and report keep their
# code in pipeline/learning and pipeline/report) and its own command module
OWN_STAGE = {"ingest", "sync", "locate", "calibrate", "gate", "split"}
SHARED = {"pipeline/stages/__init__.py", "pipeline/commands/__init__.py"}
CLUSTER = {"pipeline/run/cluster.py", "pipeline/run/wire.py", "pipeline/run/chain.py", "pipeline/run/recording.py"}


@pytest.mark.parametrize("stage", sorted(ENTRY_POINTS))
def test_a_stage_runs_no_other_stages_code(stage):
    deps = set(stage_code_deps(stage))
    stage_code = {d for d in deps if d.startswith(("pipeline/stages/", "pipeline/commands/"))} - SHARED
    allowed = {f"pipeline/stages/{stage}.py"} if stage in OWN_STAGE else set()
    module, _ = ENTRY_POINTS[stage]
    if module.startswith("pipeline.commands."):
        allowed.add(module.replace(".", "/") + ".py")
    assert stage_code <= allowed, f"{stage} runs other stages' code: {sorted(stage_code - allowed)}"
    assert not deps & CLUSTER, f"{stage} depends on the run chain or cluster code: {sorted(deps & CLUSTER)}"


@pytest.mark.parametrize("stage", ["train", "evaluate"])
def test_training_does_not_depend_on_the_detector(stage):
    deps = stage_code_deps(stage)
    vision = [d for d in deps if d.startswith(("pipeline/vision/", "pipeline/ingest/", "pipeline/readers/"))]
    assert not vision, f"{stage} depends on detection code {vision}"
