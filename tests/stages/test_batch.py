"""pipeline.stages.batch: the recordings' samples in one table with splits, failures kept beside them in the
summary, and the exit status the CONTRACT gives (0 all usable, 3 some failed, 4 none usable)."""

from __future__ import annotations

import dataclasses

import pandas as pd
from frames import pandas_of

from pipeline.io.tables import load_schema
from pipeline.records import Failure
from pipeline.stages.batch import EXIT_NONE_USABLE, EXIT_OK, EXIT_SOME_FAILED, combine
from pipeline.stages.ingest import ingest_stage
from pipeline.stages.recording import finish_recording


def test_usable_recordings_are_combined_in_name_order_and_failures_are_counted(small_session, repo_params):
    robot = repo_params.load_robot()
    result = pandas_of(finish_recording(ingest_stage(small_session, repo_params, robot), repo_params, robot))
    other = dataclasses.replace(result, recording="a_copy", samples=result.samples.assign(recording="a_copy"))
    broken = Failure(recording="broken", path="/data/broken.mcap", error="/data/broken.mcap: not a recording")

    outcome = pandas_of(combine([result, broken, other], repo_params))
    n = len(result.samples)
    assert list(outcome.samples.columns) == load_schema("samples").names and len(outcome.samples) == 2 * n
    assert outcome.samples["recording"].tolist() == ["a_copy"] * n + [result.recording] * n  # by name
    assert outcome.samples["split"].notna().tolist() == (outcome.samples["status"] == "accepted").tolist()
    assert outcome.failures == [broken] and outcome.exit_code == EXIT_SOME_FAILED
    assert outcome.summary.totals.recordings == 3 and outcome.summary.totals.failed == 1
    assert outcome.summary.recording("broken").ok is False
    assert set(outcome.evidence) == {(r, i) for r in ("a_copy", result.recording) for i in result.evidence}

    assert combine([result], repo_params).exit_code == EXIT_OK
    nothing = pandas_of(combine([broken], repo_params))
    assert nothing.exit_code == EXIT_NONE_USABLE and nothing.samples.empty
    assert list(nothing.samples.columns) == load_schema("samples").names
    pd.testing.assert_frame_equal(
        pandas_of(combine([other, result], repo_params).samples), outcome.samples
    )  # order-free
