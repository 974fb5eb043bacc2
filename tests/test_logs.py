"""Logging is configured once, to stderr, in one format; -v and -q set armpipe's and the libraries' levels."""

from __future__ import annotations

import logging

import pytest

from pipeline import logs


@pytest.fixture
def restore_logging():
    root = logging.getLogger()
    saved = (list(root.handlers), root.level, logging.getLogger("pipeline").level, logs._handler, logs._verbosity)
    yield
    root.handlers[:] = saved[0]
    root.setLevel(saved[1])
    logging.getLogger("pipeline").setLevel(saved[2])
    logs._handler, logs._verbosity = saved[3], saved[4]


@pytest.mark.parametrize(
    ("verbosity", "ours", "others"),
    [("quiet", logging.ERROR, logging.ERROR), ("normal", logging.WARNING, logging.WARNING),
     ("verbose", logging.DEBUG, logging.WARNING)],
)  # fmt: skip
def test_levels_per_verbosity_and_one_handler(restore_logging, monkeypatch, verbosity, ours, others):
    monkeypatch.delenv(logs.ENV, raising=False)
    logs._handler = None
    before = len(logging.getLogger().handlers)
    logs.configure("verbose")
    logs.configure(verbosity)  # a second call changes levels only
    root = logging.getLogger()
    assert len(root.handlers) == before + 1
    assert logging.getLogger("pipeline.learning.train").getEffectiveLevel() == ours
    assert logging.getLogger("matplotlib.font_manager").getEffectiveLevel() == others
    assert logs.is_quiet() == (verbosity == "quiet")
    import os

    assert os.environ[logs.ENV] == verbosity  # for spawned workers: configure_from_env


def test_records_are_one_line_in_the_one_format(restore_logging, capsys, monkeypatch):
    # only the handler under test: a handler an earlier test in this process left behind (on the root logger,
    # or dask's own, whose scheduler thread may still log "Remove client") can write to a stream that test's
    # capture has closed since, and logging then prints a "Logging error" block to this test's stderr
    logging.getLogger().handlers[:] = []
    monkeypatch.setattr(logging, "raiseExceptions", False)
    logs._handler = None
    logs.configure("verbose")
    with logs.timed("split", logging.getLogger("pipeline.stages.split")):
        pass
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("armpipe DEBUG pipeline.stages.split: split: ") and err[0].endswith(" s")


def test_an_unknown_verbosity_is_refused(restore_logging):
    with pytest.raises(ValueError):
        logs.configure("loud")  # type: ignore[arg-type]
