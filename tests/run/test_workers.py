"""SIGTERM (to the process) and Ctrl-C (SIGINT to its process group) stop `armpipe run` and its workers
within seconds: one line, no traceback, no orphan."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[2]
ARMPIPE = str(Path(sys.executable).parent / "armpipe")
SAMPLE = ROOT / "recordings" / "lab_session_demo.mcap"
# A job started in the background of a non-interactive shell (as a CI runner may start this suite) inherits
# SIGINT ignored, and so would armpipe, rightly deaf to Ctrl-C then: the run gets SIGINT's default, as a
# command typed at a terminal has.
SIGINT_AS_A_TERMINAL_GIVES = [
    sys.executable,
    "-c",
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])",
]


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "Ctrl-C"])
def test_a_signal_stops_the_run_and_its_workers(tmp_path, sig, code):
    for name in ("a", "b"):
        shutil.copy2(SAMPLE, tmp_path / f"session_{name}.mcap")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            *SIGINT_AS_A_TERMINAL_GIVES,
            ARMPIPE,
            "run",
            str(tmp_path / "session_a.mcap"),
            str(tmp_path / "session_b.mcap"),
            "--out",
            str(out),
            "--params",
            str(ROOT / "params.yaml"),
            "--skip-train",
            "--no-progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell job has
        env={**os.environ, "ARMPIPE_WORKERS": "2"},  # two small recordings would otherwise run in this process
    )
    parent = psutil.Process(proc.pid)
    workers: list[psutil.Process] = []
    while proc.poll() is None:  # an event, not a delay: the pool's two workers exist
        workers = [c for c in parent.children(recursive=True) if "spawn" in " ".join(c.cmdline())]
        if len(workers) >= 2:
            break
        time.sleep(0.05)  # polling interval only; nothing depends on how long anything takes
    assert len(workers) >= 2 and proc.poll() is None, "the run ended before its workers started"
    # Stopped workers cannot finish a recording, so the run is certainly still going when the signal
    # arrives, however loaded the machine: the signal may come while the workers import, or while they read.
    for worker in workers:
        worker.suspend()
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # what Ctrl-C in a terminal does: the run and its workers all get it
    else:
        proc.send_signal(sig)
    for worker in workers:  # resumed, so the parent's SIGTERM to each of them takes effect at once
        with contextlib.suppress(psutil.NoSuchProcess):
            worker.resume()
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"workers still running: {alive}"
    assert not list(out.rglob("*.tmp")) if out.exists() else True


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt in this process for the test, whatever the launcher left (see above)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_a_ctrl_c_while_the_workers_start_is_deferred_not_dropped(ctrl_c_raises):
    """SIGINT arriving in the window where workers are spawned (SIGINT held back) is raised once they are."""
    from pipeline.run import workers

    with pytest.raises(KeyboardInterrupt), workers._signals_deferred_while_spawning():
        os.kill(os.getpid(), signal.SIGINT)  # held back: nothing is raised here
        assert signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
        workers._spawned()  # the workers are started: the Ctrl-C is raised now
        pytest.fail("the deferred Ctrl-C was dropped")
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_sigterm_while_the_workers_start_is_deferred_not_acted_on_mid_spawn():
    """SIGTERM in the spawn window is recorded, not raised (a spawn cut short leaves a child reading a closed
    pipe, with a traceback and outside the pool's list), and raises Terminated once the workers are started."""
    from pipeline.run import workers

    before = signal.getsignal(signal.SIGTERM)
    workers.install_signal_handlers()
    try:
        handler = signal.getsignal(signal.SIGTERM)
        spawning_went_on = False
        with pytest.raises(workers.Terminated), workers._signals_deferred_while_spawning():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0)  # a point where Python runs pending handlers: the recorder, which raises nothing
            spawning_went_on = True
            workers._spawned()
            pytest.fail("the deferred SIGTERM was dropped")
        assert spawning_went_on
        assert signal.getsignal(signal.SIGTERM) is handler
    finally:
        signal.signal(signal.SIGTERM, before)


# A SIGTERM that lands between a worker's spawn and the parent writing its start-up data: what CI once hit.
SIGTERM_MID_SPAWN = """
import os, signal
from multiprocessing import util
from pipeline.run import workers

workers.install_signal_handlers()
spawn = util.spawnv_passfds

def spawn_then_sigterm(path, args, fds):
    pid = spawn(path, args, fds)
    if "--multiprocessing-fork" in args:  # a pool worker, not the resource tracker
        os.kill(os.getpid(), signal.SIGTERM)
    return pid

util.spawnv_passfds = spawn_then_sigterm
try:
    with workers.local_pool(2) as pool:
        futures = [pool.submit(os.getpid) for _ in range(2)]
        workers._spawned()
        [future.result() for future in futures]
    print("finished")
except workers.Terminated:
    print("terminated")
"""


def test_a_sigterm_mid_spawn_stops_every_worker_without_a_traceback():
    """Every worker is fully started, then stopped: none reads a closed pipe (EOFError) or is left out.
    The output pipes close only when every process holding them has exited, an orphan included."""
    done = subprocess.run(
        [sys.executable, "-c", SIGTERM_MID_SPAWN],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.stdout.strip() == "terminated", done.stderr
    assert done.stderr == ""


def test_no_ctrl_c_while_the_workers_start_raises_nothing(ctrl_c_raises):
    from pipeline.run import workers

    with workers._signals_deferred_while_spawning():
        workers._spawned()
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_worker_spawned_in_the_window_cannot_take_a_ctrl_c_while_it_imports():
    """The worker inherits SIGINT blocked (a Ctrl-C to the process group waits, then is ignored by
    _worker_init), so it never prints a KeyboardInterrupt traceback of its own."""
    from pipeline.run import workers

    with workers._signals_deferred_while_spawning():
        child = subprocess.run(
            [sys.executable, "-c", "import signal; print(signal.SIGINT in signal.pthread_sigmask(0, set()))"],
            capture_output=True,
            text=True,
            check=True,
        )
        workers._spawned()
    assert child.stdout.strip() == "True"
