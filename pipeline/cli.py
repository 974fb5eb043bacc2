"""The `armpipe` command line (see ../shared/CONTRACT.md). Bad input ends in one line on stderr, never a traceback.

No ``from __future__ import annotations`` here: typer reads every command's parameter annotations whenever the
app runs, and as strings it would evaluate each one again (~17 ms of every command's start-up, measured).
"""

import gc
import json
import logging
import os
import sys
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from pipeline import __version__, logs
from pipeline.errors import PipelineError
from pipeline.textsafe import safe_text

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="armpipe: robot-arm lab recordings -> gated LED/FK datasets -> FK/IK models.",
)


class PlainUsageCommand(typer.core.TyperCommand):
    """A usage line as in man pages, ``armpipe run [OPTIONS] RECORDING...``: without the braces typer puts
    around required arguments (``{recordings}``), which read as literal text."""

    def collect_usage_pieces(self, ctx):  # type: ignore[no-untyped-def]
        pieces = super().collect_usage_pieces(ctx)
        return [p[1:].replace("}", "", 1) if p.startswith("{") else p for p in pieces]


EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_INTERNAL = 1
ParamsOpt = Annotated[
    Path,
    typer.Option(
        "--params", help="params YAML (default: ./params.yaml, else armpipe's built-in defaults)", show_default=False
    ),
]
log = logging.getLogger(__name__)


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"armpipe {__version__}")
        raise typer.Exit(0)


@app.callback()
def _global_options(
    ctx: typer.Context,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="debug log on stderr: training epochs, per-stage timings")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="only errors: no progress, no summary table")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_show_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """Global options, before the command: ``armpipe -v run ...``."""
    if verbose and quiet:
        raise typer.BadParameter("-v and -q exclude each other", param_hint="'--verbose' / '--quiet'")
    logs.configure("verbose" if verbose else "quiet" if quiet else "normal")
    start = time.perf_counter()
    command = ctx.invoked_subcommand
    ctx.call_on_close(lambda: log.debug("armpipe %s took %.2f s", command, time.perf_counter() - start))


DEFAULT_PARAMS_FILE = Path("params.yaml")


def _params(path: Path | None):
    """``--params``; else ./params.yaml; else armpipe's defaults with its bundled robot file (never ``robots/``
    of the working directory, which outside the repository is not armpipe's)."""
    from pipeline.params import load_params, params_from_dict
    from pipeline.resources import bundled_robot_for

    if path is not None and path != DEFAULT_PARAMS_FILE:
        return load_params(path)
    if DEFAULT_PARAMS_FILE.exists():
        return load_params(DEFAULT_PARAMS_FILE)
    defaults = load_params(None)
    bundled = bundled_robot_for(Path(defaults.raw["robot"]))
    log.info("no ./params.yaml: armpipe's default parameters, robot %s", bundled or defaults.raw["robot"])
    return params_from_dict({"robot": str(bundled)}, base_dir=Path.cwd()) if bundled is not None else defaults


def _check_out(out: Path, *inputs: Path, params: Path | None = None):
    """A stage's ``--out`` directory checked before any work (a file, not writable, or an input or inside one:
    exit 2 in one line), then its params loaded (returned; ``params`` None: nothing loaded)."""
    from pipeline.io.outdir import check_out_dir

    check_out_dir(out, inputs)
    return _params(params) if params is not None else None


def _recordings(inputs: list[Path]) -> list[Path]:
    from pipeline.readers import find_recordings

    found = find_recordings(inputs)
    if not found:
        raise PipelineError("no recordings found in " + ", ".join(str(p) for p in inputs))
    return found


@app.command(cls=PlainUsageCommand)
def inspect(
    recording: Annotated[Path, typer.Argument(help="a .mcap/.bag file or a rosbag2 directory")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
    params: Annotated[Path | None, typer.Option("--params", help="params YAML (expected topics)")] = None,
) -> None:
    """What is in a recording: topics, types, counts, rates, time span, and problems found."""
    from pipeline.commands.inspect import format_inspect, inspect_recording

    report = inspect_recording(recording, _params(params))
    # JSON escapes control characters itself; the table quotes names from the recording: made inert here
    if as_json:
        typer.echo(json.dumps(report, indent=2, sort_keys=True))
    else:
        typer.echo(safe_text(format_inspect(report), keep_newlines=True))


@app.command()
def simulate(
    out: Annotated[Path, typer.Argument(help="recording to write (.mcap/.bag file, or a directory for rosbag2)")],
    fmt: Annotated[str, typer.Option("--format", help="mcap | mcap-ros1 | bag | rosbag2 | rosbag2-mcap")] = "mcap",
    duration: Annotated[float, typer.Option("--duration", help="seconds")] = 20.0,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    width: Annotated[int, typer.Option("--width")] = 640,
    height: Annotated[int, typer.Option("--height")] = 480,
    color: Annotated[str, typer.Option("--color", help="rgb8 | bgr8 | jpeg (raw = rgb8)")] = "rgb8",
    depth: Annotated[str, typer.Option("--depth", help="16UC1 | 32FC1")] = "16UC1",
    robot: Annotated[Path | None, typer.Option("--robot", help="robot YAML")] = None,
    params: Annotated[Path | None, typer.Option("--params", help="params YAML (topics, camera, gate)")] = None,
    events: Annotated[bool, typer.Option("--events/--no-events", help="LED hidden, depth holes, gaps")] = True,
    tf_static: Annotated[bool, typer.Option("--tf-static/--no-tf-static")] = True,
    depth_background: Annotated[
        str, typer.Option("--depth-background", help="wall (noisy room depth) | backdrop (no depth behind the arm)")
    ] = "wall",
    second_led: Annotated[
        bool, typer.Option("--second-led", help="the other arm's LED in view, passing within tens of px")
    ] = False,
    camera_move: Annotated[
        str | None,
        typer.Option(
            "--camera-move",
            help="a bumped camera: T,DX,DY,DZ[,DROLL,DPITCH,DYAW] (s after the start, mm, degrees; in camera_link)",
        ),
    ] = None,
) -> None:
    """A realistic synthetic session with its ground truth (<stem>.truth.parquet beside it)."""
    from pipeline.errors import ConfigError
    from pipeline.simulate import SimConfig, simulate_session
    from pipeline.simulate.session import truth_path_for

    if out.exists() and not truth_path_for(out).is_file():  # a recording that is not one of ours: never replaced
        raise ConfigError(
            f"exists and is not a simulated session (no {truth_path_for(out).name} beside it): armpipe simulate "
            "never replaces a recording; choose another path",
            path=out,
        )

    config = SimConfig.from_cli_options(  # every option, by its name; a bad value is a ConfigError (exit 2)
        fmt=fmt,
        duration=duration,
        seed=seed,
        width=width,
        height=height,
        color=color,
        depth=depth,
        robot=robot,
        params=params,
        events=events,
        tf_static=tf_static,
        depth_background=depth_background,
        second_led=second_led,
        camera_move=camera_move,
    )
    result = simulate_session(out, config)
    if not logs.is_quiet():
        typer.echo(f"wrote {result.recording} ({result.n_frames} color frames) and {result.truth}")


@app.command(cls=PlainUsageCommand)
def run(
    recordings: Annotated[
        list[Path], typer.Argument(help="recordings or folders of recordings", metavar="RECORDING...")
    ],
    out: Annotated[str, typer.Option("--out", help="output directory", metavar="<path>")],
    params: ParamsOpt = Path("params.yaml"),
    skip_train: Annotated[bool, typer.Option("--skip-train", help="stop after the dataset and its QA")] = False,
    cluster: Annotated[str | None, typer.Option("--cluster", help="Dask scheduler, e.g. tcp://host:8786")] = None,
    tls_ca_file: Annotated[Path | None, typer.Option("--tls-ca-file", help="CA of a tls:// scheduler")] = None,
    tls_cert: Annotated[Path | None, typer.Option("--tls-cert", help="this client's certificate")] = None,
    tls_key: Annotated[Path | None, typer.Option("--tls-key", help="this client's private key")] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="progress bars on a terminal (else a line per stage)")
    ] = True,
    cache: Annotated[
        Path | None,
        typer.Option("--cache", help="per-recording cache, shareable by runs (default: OUT/.armpipe-cache)"),
    ] = None,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="process every recording, keep nothing")] = False,
) -> None:
    """Every stage, end to end, for a batch of recordings. A recording whose bytes, per-recording params and
    armpipe version are unchanged since an earlier run with the same cache is not read again (docs/archive.md)."""
    from pipeline.io.outdir import check_out_dir
    from pipeline.run.terminal import run_with_progress

    p = _params(params)
    if not out.strip():  # Path("") would be the current folder
        raise PipelineError("--out is empty: name a directory for the outputs")
    check_out_dir(Path(out), recordings)  # before the recordings are even listed; never inside an input folder
    paths = _recordings(recordings)
    show = progress and not logs.is_quiet()
    tls = None
    if tls_ca_file or tls_cert or tls_key:
        from pipeline.run.chain import ClusterTLS

        tls = ClusterTLS(tls_ca_file, tls_cert, tls_key)
    from pipeline.io.cache import DEFAULT_DIRNAME

    cache_dir = None if no_cache else (cache if cache is not None else Path(out) / DEFAULT_DIRNAME)
    if cache is not None and not no_cache:  # checked as --out is: a folder, writable, never inside an input
        check_out_dir(cache, recordings, option="--cache")
    code = run_with_progress(
        paths, p, Path(out), skip_train=skip_train, cluster=cluster, tls=tls, show_progress=show, cache=cache_dir
    )
    raise typer.Exit(code)


@app.command("dvc-stages")
def dvc_stages(params: ParamsOpt = Path("params.yaml")) -> None:
    """Write archive.yaml from params' recordings folder: dvc.yaml's per-recording stages, one per recording."""
    from pipeline.commands.archive import ARCHIVE_FILE, write_archive

    added, removed, kept = write_archive(_params(params))
    if not logs.is_quiet():
        typer.echo(
            f"{ARCHIVE_FILE}: {len(added) + len(kept)} recordings ({len(added)} new, {len(removed)} removed)"
            + "".join(f"\n  + {safe_text(n)}" for n in added)
            + "".join(f"\n  - {safe_text(n)}" for n in removed)
        )


# --- one subcommand per DVC stage -------------------------------------------------------------------


@app.command()
def ingest(
    out: Annotated[Path, typer.Option("--out", help="ingest directory (one folder per recording)")],
    recordings: Annotated[list[Path] | None, typer.Argument(help="default: params 'recordings'")] = None,
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Read each recording once: small streams, LED detections, depth windows, crops."""
    from pipeline.commands.ingest import dvc_ingest

    p = _params(params)
    paths = _recordings(recordings or [p.recordings_path])
    _check_out(out, *paths)
    failed = dvc_ingest(paths, p, out)
    for line in failed:
        typer.echo(f"armpipe: skipped {safe_text(line)}", err=True)


@app.command()
def sync(
    ingest_dir: Annotated[Path, typer.Option("--ingest", help="the ingest stage's output directory")],
    out: Annotated[Path, typer.Option("--out", help="sync directory (one folder per recording)")],
    params: ParamsOpt = Path("params.yaml"),
    recording: Annotated[
        list[str] | None, typer.Option("--recording", help="only this recording's folder (repeatable)")
    ] = None,
) -> None:
    """Joints interpolated at every color stamp; stamp and pairing figures."""
    from pipeline.commands.sync import dvc_sync

    p = _check_out(out, ingest_dir, params=params)
    dvc_sync(ingest_dir, p, out, recording or ())


@app.command()
def locate(
    ingest_dir: Annotated[Path, typer.Option("--ingest", help="the ingest stage's output directory")],
    out: Annotated[Path, typer.Option("--out", help="locate directory (one folder per recording)")],
    params: ParamsOpt = Path("params.yaml"),
    recording: Annotated[
        list[str] | None, typer.Option("--recording", help="only this recording's folder (repeatable)")
    ] = None,
) -> None:
    """Robust depth at each detected LED and its world position (the LED itself is detected at ingest)."""
    from pipeline.commands.locate import dvc_locate

    p = _check_out(out, ingest_dir, params=params)
    dvc_locate(ingest_dir, p, out, recording or ())


# `detect` was this stage's name before it was named for what it does; kept so scripts keep working.
app.command("detect", hidden=True)(locate)


@app.command()
def calibrate(
    out: Annotated[Path, typer.Option("--out", help="directory; the calibration goes to OUT/calibration/")],
    recordings: Annotated[list[Path] | None, typer.Argument(help="recordings or folders of recordings")] = None,
    params: ParamsOpt = Path("params.yaml"),
    ingest_dir: Annotated[Path | None, typer.Option("--ingest", help="DVC: the ingest stage's output")] = None,
    sync_dir: Annotated[Path | None, typer.Option("--sync", help="DVC: the sync stage's output")] = None,
    locate_dir: Annotated[Path | None, typer.Option("--locate", help="DVC: the locate stage's output")] = None,
) -> None:
    """Camera extrinsics, camera time offsets and the arm's DH from the recordings (OUT/calibration/)."""
    from pipeline.io.outdir import check_out_dir

    p = _params(params)
    check_out_dir(out, [d for d in (ingest_dir, sync_dir, locate_dir) if d is not None] + list(recordings or []))
    if ingest_dir is not None:
        from pipeline.commands.calibrate import dvc_calibrate

        if sync_dir is None or locate_dir is None:
            raise typer.BadParameter("--ingest needs --sync and --locate too")
        dvc_calibrate(ingest_dir, sync_dir, locate_dir, p, out)
        return
    from pipeline.calibration.adopt import summary_from_dir
    from pipeline.run.chain import calibrate_recordings

    folder = calibrate_recordings(_recordings(recordings or [p.recordings_path]), p, out)
    typer.echo(f"wrote {folder / 'robot.yaml'} and {folder / 'calibration.json'}")
    block = summary_from_dir(folder, p)
    if block is not None:  # what a run would use of it, and what stays nominal and why
        typer.echo(safe_text(block["line"]))


@app.command()
def gate(
    ingest_dir: Annotated[Path, typer.Option("--ingest", help="the ingest stage's output directory")],
    sync_dir: Annotated[Path, typer.Option("--sync", help="the sync stage's output directory")],
    locate_dir: Annotated[Path, typer.Option("--locate", help="the locate stage's output directory")],
    out: Annotated[Path, typer.Option("--out", help="gated samples Parquet")],
    params: ParamsOpt = Path("params.yaml"),
    calibration: Annotated[
        Path | None, typer.Option("--calibration", help="calibration folder (used where params say calibrated)")
    ] = None,
) -> None:
    """FK vs camera: RMSE and range gates, one status per frame."""
    from pipeline.commands.gate import dvc_gate
    from pipeline.io.outdir import refuse_writing_over

    if out.is_dir():
        raise PipelineError("--out is a directory; gate writes one Parquet file", path=out)
    refuse_writing_over(out, [d for d in (ingest_dir, sync_dir, locate_dir, calibration) if d is not None])
    dvc_gate(ingest_dir, sync_dir, locate_dir, _params(params), out, calibration)


@app.command()
def split(
    samples: Annotated[Path, typer.Option("--samples", help="gated samples Parquet")],
    out: Annotated[Path, typer.Option("--out", help="directory for samples.parquet, splits/ and dwells.parquet")],
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Trajectories, trajectory-aware train/val/test splits and the dwells' averaged samples."""
    from pipeline.commands.split import dvc_split

    p = _check_out(out, samples, params=params)
    dvc_split(samples, p, out)


@app.command()
def train(
    splits: Annotated[Path, typer.Option("--splits", help="train/val/test .parquet or seed .csv folder, or one CSV")],
    out: Annotated[Path, typer.Option("--out", help="models directory")],
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Train the FK and IK models from split files alone (Parquet or the seed's CSV); export ONNX."""
    from pipeline.learning.train import train_models

    p = _check_out(out, splits, params=params)
    summary = train_models(splits, p, out)
    typer.echo(json.dumps(summary, indent=2, sort_keys=True, default=str))


@app.command()
def evaluate(
    models: Annotated[Path, typer.Option("--models", help="models directory (fk.onnx, ik.onnx)")],
    splits: Annotated[Path, typer.Option("--splits", help="directory of train/val/test .parquet")],
    out: Annotated[Path, typer.Option("--out", help="directory for metrics.json, plots and figures")],
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Per-split errors of the exported models (through onnxruntime)."""
    from pipeline.learning.evaluate import evaluate_models

    p = _check_out(out, models, splits, params=params)
    evaluate_models(models, splits, p, out)


@app.command()
def report(
    data: Annotated[Path, typer.Option("--data", help="the DVC data directory")],
    out: Annotated[Path, typer.Option("--out", help="qa directory")],
    params: ParamsOpt = Path("params.yaml"),
    metrics: Annotated[Path | None, typer.Option("--metrics", help="metrics.json")] = None,
) -> None:
    """qa/summary.json and the self-contained qa/report.html."""
    from pipeline.commands.report import dvc_report

    p = _check_out(out, *(m for m in (metrics,) if m is not None), params=params)
    dvc_report(data, p, out, metrics)


@app.command("synth-dataset", cls=PlainUsageCommand)
def synth_dataset(
    out: Annotated[Path, typer.Argument(help="directory for train/val/test.parquet")],
    n_train: Annotated[int, typer.Option("--n-train")] = 40000,
    n_val: Annotated[int, typer.Option("--n-val")] = 5000,
    n_test: Annotated[int, typer.Option("--n-test")] = 5000,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    joint_noise: Annotated[float, typer.Option("--joint-noise", help="rad, Gaussian sigma")] = 0.0,
    params: ParamsOpt = Path("params.yaml"),
) -> None:
    """Random joints within limits -> nominal FK, as split Parquet files (pre-training, tests)."""
    from pipeline.learning.synth import write_synth_splits

    p = _params(params)
    paths = write_synth_splits(out, p.load_robot(), n_train, n_val, n_test, seed, joint_noise)
    for name, path in paths.items():
        if not logs.is_quiet():
            typer.echo(f"{name}: {path}")


# --- export: a run directory for other tools (LeRobot, Foxglove) ---------------------------------------------

export_app = typer.Typer(no_args_is_help=True, help="A run directory for other tools: LeRobot datasets, Foxglove.")
app.add_typer(export_app, name="export")
RecordingOpt = Annotated[
    list[str] | None, typer.Option("--recording", help="export only this recording (repeatable; default: all)")
]
SearchOpt = Annotated[
    list[Path] | None, typer.Option("--recordings", help="folder to look for moved recordings in (repeatable)")
]


def _export_robot(params: Path | None):
    """The robot of the params (its name, its frames), or None without a params file."""
    if params is None and not Path("params.yaml").exists():
        return None
    return _params(params).load_robot()


@export_app.command("lerobot", cls=PlainUsageCommand)
def export_lerobot_cmd(
    run_dir: Annotated[Path, typer.Argument(help="the --out directory of `armpipe run`")],
    out: Annotated[Path, typer.Argument(help="new LeRobotDataset directory")],
    episodes: Annotated[str, typer.Option("--episodes", help="trajectory | recording")] = "trajectory",
    recording: RecordingOpt = None,
    recordings: SearchOpt = None,
    repo_id: Annotated[str | None, typer.Option("--repo-id", help="default: armpipe/<OUT name>")] = None,
    task: Annotated[str | None, typer.Option("--task", help="the episodes' task text")] = None,
    params: Annotated[Path | None, typer.Option("--params", help="params YAML (robot model)")] = None,
) -> None:
    """The run's accepted frames as a LeRobotDataset (format v3.0), written with LeRobot's own API."""
    from pipeline.exporters.lerobot import DEFAULT_TASK, export_lerobot

    robot = _export_robot(params)
    result = export_lerobot(
        run_dir,
        out,
        episodes=episodes,
        recordings=recording,
        search=recordings or (),
        repo_id=repo_id,
        task=task or DEFAULT_TASK,
        robot_type=robot.model if robot is not None else None,  # the model (hex7bot), not the arm (left_arm)
    )
    if not logs.is_quiet():
        splits = ", ".join(f"{k} {v}" for k, v in result.splits.items())
        typer.echo(
            f"wrote {result.root}: {result.episodes} episodes, {result.frames} frames at {result.fps} fps ({splits})"
        )


@export_app.command("foxglove", cls=PlainUsageCommand)
def export_foxglove_cmd(
    run_dir: Annotated[Path, typer.Argument(help="the --out directory of `armpipe run`")],
    out: Annotated[Path, typer.Argument(help="the .mcap file to write")],
    recording: RecordingOpt = None,
    recordings: SearchOpt = None,
    image: Annotated[str, typer.Option("--image", help="jpeg | raw (rgb8, lossless, ~8x larger)")] = "jpeg",
    jpeg_quality: Annotated[int, typer.Option("--jpeg-quality", min=1, max=100)] = 90,
    params: Annotated[Path | None, typer.Option("--params", help="params YAML (the robot: arm frames)")] = None,
) -> None:
    """Frames, annotations, 3D points, transforms and per-frame status as an MCAP file for the Foxglove app."""
    from pipeline.exporters.foxglove import export_foxglove

    result = export_foxglove(
        run_dir,
        out,
        _export_robot(params),
        recordings=recording,
        search=recordings or (),
        image_format=image,
        jpeg_quality=jpeg_quality,
    )
    if not logs.is_quiet():
        typer.echo(f"wrote {result.path}: {result.frames} frames of {', '.join(result.recordings)}")


def main(argv: list[str] | None = None) -> None:
    """Console entry point. Exit status: 0 done; 2 usage errors (click's own message) and bad input
    (PipelineError: one line); 130 interrupted; 1 anything unforeseen (one line; ``-v`` or ARMPIPE_DEBUG=1 adds
    the traceback). Commands may end with other codes of their own (``run``: 4 when no recording was usable).

    Called by a program's main module (the ``armpipe`` script, ``python -m pipeline.cli``, ``python -c``), the
    process ends through :func:`exit_without_teardown`; called from other code (tests), it raises SystemExit.
    """
    top_level = sys._getframe(1).f_globals.get("__name__") == "__main__"
    try:
        _main(argv, own_process=top_level)
    except SystemExit as done:
        if top_level:
            exit_without_teardown(done.code)
        raise


def exit_without_teardown(code: object) -> NoReturn:
    """End the process as ``sys.exit(code)`` would, less the interpreter's teardown.

    Everything of a normal exit that is seen outside the process still happens, in the same order: threads are
    joined (concurrent.futures' exit hooks included), atexit handlers run (multiprocessing's, logging's), the
    standard streams are flushed. Skipped is only the freeing of every module and object one by one (pandas,
    pyarrow, matplotlib, the decoded frames): 0.2-0.9 s of every command, for memory the system takes back at
    once.
    """
    import atexit
    import contextlib
    import threading

    status = 0 if code is None else code if isinstance(code, int) else 1
    if not isinstance(code, int | None):
        print(code, file=sys.stderr)  # what sys.exit does with a message
    try:
        shutdown = getattr(threading, "_shutdown", None)  # what the interpreter calls first at exit
        if shutdown is not None:
            shutdown()
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more can be said
                stream.flush()
        os._exit(status)


@contextmanager
def _start_up_frozen(own_process: bool) -> Iterator[None]:
    """The garbage collector off while the modules every command needs are imported, then what they made frozen
    (``gc.freeze``): those objects live as long as the process, yet each later full collection would walk them
    all again (collections of a 1 s run: 55-95 ms -> 13-17 ms). Only in a process of its own: called from other
    code (tests), main leaves that program's collector alone."""
    if not own_process or not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        gc.enable()


GLOBAL_OPTIONS = ("-v", "--verbose", "-q", "--quiet", "--version")


def _old_spellings(argv: list[str] | None) -> list[str] | None:
    """Old option names that scripts still use, as today's: ``gate --detect DIR`` is ``gate --locate DIR``
    (accepted, not shown in ``gate --help``)."""
    if argv is None:
        argv = sys.argv[1:]
    if "gate" not in argv:
        return argv
    at = argv.index("gate")
    rest = [
        "--locate" if a == "--detect" else ("--locate=" + a[len("--detect=") :] if a.startswith("--detect=") else a)
        for a in argv[at + 1 :]
    ]
    return [*argv[: at + 1], *rest]


def _global_option_hint(err: Exception) -> str | None:
    """For ``armpipe run ... -v``: a global option given after the command, and where it goes."""
    name = getattr(err, "option_name", None)
    if name in GLOBAL_OPTIONS:
        return f"armpipe: {name} is a global option: it goes before the command, e.g. armpipe {name} run ..."
    return None


def _main(argv: list[str] | None, own_process: bool = False) -> None:
    argv = _old_spellings(argv)
    try:
        with _start_up_frozen(own_process):
            from pipeline.run.workers import install_signal_handlers

        install_signal_handlers()
        code = app(args=argv, prog_name="armpipe", standalone_mode=False)  # returns typer.Exit's code
        if code == EXIT_INTERRUPTED:  # typer turns Ctrl-C into a silent exit code 130
            typer.echo("armpipe: interrupted; workers stopped, no partial output kept", err=True)
        sys.exit(code if isinstance(code, int) else 0)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except PipelineError as err:
        typer.echo(f"armpipe: error: {safe_text(err)}", err=True)
        sys.exit(getattr(err, "exit_code", EXIT_USAGE))
    except _terminated():
        typer.echo("armpipe: terminated (SIGTERM); workers stopped, no partial output kept", err=True)
        sys.exit(143)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("armpipe: interrupted; workers stopped, no partial output kept", err=True)
        sys.exit(130)
    except Exception as err:
        usage = _click_exception(err)
        if usage is not None:  # usage errors: unknown command or option, missing argument, bad value
            usage.show()
            hint = _global_option_hint(usage)
            if hint:
                typer.echo(hint, err=True)
            sys.exit(usage.exit_code)
        if os.environ.get("ARMPIPE_DEBUG") or logs.verbosity() == "verbose":
            traceback.print_exc()
        typer.echo(
            f"armpipe: internal error: {type(err).__name__}: {safe_text(err)} (set ARMPIPE_DEBUG=1 for a traceback)",
            err=True,
        )
        sys.exit(EXIT_INTERNAL)


def _terminated() -> type[BaseException]:
    """The SIGTERM exception, or a class nothing raises when the import itself was interrupted."""
    try:
        from pipeline.run.workers import Terminated
    except BaseException:
        return type("NeverRaised", (BaseException,), {})
    return Terminated


def _click_exception(err: Exception):
    """``err`` if it is one of click's own exceptions, else None.

    typer >= 0.20 vendors click as ``typer._click`` (its ClickException subclasses the public
    ``typer.TyperException``), so ``click.ClickException`` never matches what it raises; older typer raises the
    real click's. Both are recognised by the ``show()`` and ``exit_code`` that every ClickException has.
    """
    classes: list[type] = [typer.TyperException]
    try:
        import click

        classes.append(click.ClickException)
    except ImportError:  # pragma: no cover - click is a dependency of older typer only
        pass
    if isinstance(err, tuple(classes)) and callable(getattr(err, "show", None)):
        return err
    return None


if __name__ == "__main__":
    main()
