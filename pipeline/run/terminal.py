"""What `armpipe run` shows on the terminal: progress per recording and per stage, then a summary table."""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from rich.console import Console
from rich.table import Table

from pipeline import logs
from pipeline.io.summary import BatchSummary
from pipeline.io.tables import STATUSES
from pipeline.params import Params
from pipeline.records import Failure, RecordingResult
from pipeline.run.chain import BatchOutcome, run_batch
from pipeline.textsafe import safe_cell, safe_markup, safe_text

_SHORT = {
    "led_not_found": "no LED",
    "depth_invalid": "no depth",
    "no_joint_state": "no joints",
    "x_out_of_range": "x range",
    "rmse_above_gate": "RMSE",
}


class _NoBar:
    """The little of a tqdm bar that run_with_progress uses, doing nothing: without bars (``--no-progress``,
    ``-q``) tqdm is not imported at all (~20 ms of start-up, most of it importlib.metadata finding its version)."""

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str = "") -> None:
        pass

    def close(self) -> None:
        pass


def run_with_progress(
    paths: Sequence[Path],
    params: Params,
    out_dir: Path,
    *,
    skip_train: bool = False,
    cluster: str | None = None,
    tls=None,
    show_progress: bool = True,
    cache: Path | None = None,
) -> int:
    from pipeline.io.outdir import check_out_dir
    from pipeline.readers import check_unique_names

    # before any progress bar: a refused batch prints one line only
    check_unique_names(paths)
    check_out_dir(out_dir, paths)
    params.load_robot()
    from pipeline.params import wants_calibration

    calibrate = ["calibrate"] if wants_calibration(params) else []  # skipped when no recording could be read
    stages = ["ingest -> sync -> locate -> gate", *calibrate, "split"]
    stages += ([] if skip_train else ["train", "evaluate"]) + ["report"]
    bars = show_progress and _is_terminal(sys.stderr)
    lines = show_progress and not bars  # a log file or a pipe: a plain line per stage, never \r or ESC[A
    if bars:
        from tqdm import tqdm

        rec_bar = tqdm(total=len(paths), desc="recordings", unit="rec", file=sys.stderr, leave=True)
        stage_bar = tqdm(total=len(stages), desc="stages", unit="stage", file=sys.stderr, leave=True)
        write = tqdm.write  # a line above the bars, which are drawn again below it
    else:
        rec_bar = stage_bar = _NoBar()
        write = print
    started: list[str] = []
    done: list[str] = []

    def on_recording(result: RecordingResult | Failure) -> None:
        rec_bar.set_postfix_str(safe_text(result.recording)[:30])
        rec_bar.update(1)
        done.append(result.recording)
        if isinstance(result, Failure):
            write(f"armpipe: skipped {safe_text(result.error)}", file=sys.stderr)
        elif lines:
            print(f"armpipe: recording {len(done)}/{len(paths)} read: {safe_text(result.recording)}", file=sys.stderr)

    def on_stage(name: str) -> None:
        if name == "split" and "calibrate" in stages and "calibrate" not in started:
            stages.remove("calibrate")  # nothing to calibrate from: one stage fewer
            stage_bar.total = len(stages)
        if started:
            stage_bar.update(1)
        started.append(name)
        stage_bar.set_postfix_str(name)
        if lines:
            print(f"armpipe: stage {len(started)}/{len(stages)}: {name}", file=sys.stderr, flush=True)

    with _training_progress(stage_bar if bars else None, lines):
        outcome = run_batch(
            paths,
            params,
            out_dir,
            skip_train=skip_train,
            cluster=cluster,
            tls=tls,
            on_recording=on_recording,
            on_stage=on_stage,
            cache=cache,
        )
    stage_bar.update(1)
    rec_bar.close()
    stage_bar.close()
    print_summary(outcome, out_dir)
    return outcome.exit_code


@contextmanager
def _training_progress(bar, lines: bool) -> Iterator[None]:
    """Training's epochs without -v: on the stage bar's label (a terminal), else a plain line for about every
    tenth epoch. With -v the epochs are logged as they always were, and nothing is added here."""
    train_log = logging.getLogger("pipeline.learning.train")
    if (bar is None and not lines) or train_log.isEnabledFor(logging.INFO):
        yield
        return

    class Epochs(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            message = record.getMessage()
            if bar is not None:
                bar.set_postfix_str(f"train: {message[:60]}")
                return
            args = record.args if isinstance(record.args, tuple) else ()
            if message.startswith("epoch") and len(args) >= 2:
                epoch, epochs = int(args[0]), int(args[1])
                if epoch != 1 and epoch % max(1, epochs // 10) != 0:
                    return
            print(f"armpipe: train: {message}", file=sys.stderr, flush=True)

    handler = Epochs(logging.INFO)
    level, propagate = train_log.level, train_log.propagate
    train_log.setLevel(logging.INFO)
    train_log.propagate = False  # the epochs go to the bar or the lines only, not to the log on stderr
    train_log.addHandler(handler)
    try:
        yield
    finally:
        train_log.removeHandler(handler)
        train_log.setLevel(level)
        train_log.propagate = propagate


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def print_summary(outcome: BatchOutcome, out_dir: Path) -> None:
    """The run's summary table on stdout (nothing under ``-q``). Recording names, errors and problems come from
    the recordings, so they are printed as inert text (no markup, control characters made visible)."""
    if logs.is_quiet():
        return
    console = Console(file=sys.stdout, width=140, emoji=False)  # a path's ":smile:" is text, not an emoji
    console.print(summary_table(outcome.summary))
    if not getattr(outcome, "published", True):
        console.print(
            f"nothing usable: the previous run's outputs in {safe_markup(out_dir)} are kept, unchanged "
            "(this run's QA is not written)"
        )
        return
    calibration = getattr(outcome.summary, "calibration", None)
    if isinstance(calibration, dict) and calibration.get("line"):  # what the calibration gave, what stayed nominal
        console.print(safe_text(calibration["line"]), markup=False, highlight=False)
    for line in verdict_lines(getattr(outcome, "verdict", None) or []):
        console.print(line, markup=False, highlight=False)
    outputs = ["samples.parquet", "splits/", "qa/summary.json", "qa/report.html"]
    if (out_dir / "metrics.json").exists() and outcome.summary.metrics is not None:
        outputs += ["models/ (fk.onnx, ik.onnx)", "metrics.json"]
    console.print(f"outputs in {safe_markup(out_dir)}: " + ", ".join(outputs))


VERDICT_REASONS_SHOWN = 3


def verdict_lines(reasons: Sequence) -> list[str]:
    """The QA report's verdict for the console: OK, or NEEDS ATTENTION with its top reasons (figure against
    threshold) and where the rest are."""
    if not reasons:
        return ["QA verdict: OK (every QA threshold met)"]
    out = [f"QA verdict: NEEDS ATTENTION ({len(reasons)} reason{'s' if len(reasons) != 1 else ''})"]
    for reason in reasons[:VERDICT_REASONS_SHOWN]:
        text = safe_text(getattr(reason, "message", reason))
        figure, threshold = getattr(reason, "figure", ""), getattr(reason, "threshold", "")
        if figure and threshold:
            text += f" ({safe_text(figure)}; wanted {safe_text(threshold)})"
        elif figure:
            text += f" ({safe_text(figure)})"
        out.append(f"  - {clip_words(text, 130)}")
    if len(reasons) > VERDICT_REASONS_SHOWN:
        out.append(f"  ... and {len(reasons) - VERDICT_REASONS_SHOWN} more in qa/report.html")
    return out


def clip_words(text: str, max_len: int) -> str:
    """``text`` cut to at most ``max_len`` characters at a word boundary (with an ellipsis), never mid-word."""
    if len(text) <= max_len:
        return text
    cut = text[: max_len - 1]
    space = cut.rfind(" ")
    if space > max_len // 2:
        cut = cut[:space]
    return cut.rstrip(" ;,") + "…"


def summary_table(summary: BatchSummary) -> Table:
    """qa/summary.json's ``recordings`` and ``totals`` as a rich table; every recording-derived cell is a
    :func:`~pipeline.textsafe.safe_cell`."""
    table = Table(title="armpipe run", show_lines=False)
    table.add_column("recording")
    table.add_column("frames", justify="right")
    table.add_column("accepted", justify="right")
    for s in STATUSES[:-1]:
        table.add_column(_SHORT[s], justify="right")
    table.add_column("problems")
    for name, rec in (summary.recordings or {}).items():
        counts = rec.counts or {}
        if not rec.ok:
            failed = safe_cell(clip_words(safe_text(f"FAILED: {rec.error}"), 160))
            table.add_row(safe_cell(name), "-", "-", *["-"] * (len(STATUSES) - 1), failed)
            continue
        problems = rec.problems or ()
        table.add_row(
            safe_cell(name),
            str(rec.frames),
            str(counts.get("accepted", 0)),
            *[str(counts.get(s, 0)) for s in STATUSES[:-1]],
            safe_cell(clip_words(safe_text("; ".join(map(str, problems))), 80)) if problems else "",
        )
    totals = summary.totals
    table.add_row(
        "total",
        str(totals.frames),
        str(totals.counts["accepted"]),
        *[str(totals.counts[s]) for s in STATUSES[:-1]],
        f"{totals.failed} failed" if totals.failed else "",
        style="bold",
    )
    return table
