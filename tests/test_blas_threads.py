"""Importing pipeline makes numpy's BLAS and OpenCV single-threaded (their spinning pool threads cost ingest
CPU), unless the user set OPENBLAS_NUM_THREADS / OPENCV_FOR_THREADS_NUM."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = (
    "import json, sys\n"
    "if sys.argv[1] == 'pipeline':\n"
    "    import pipeline\n"
    "import cv2, numpy, threadpoolctl\n"
    "blas = [i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']\n"
    "print(json.dumps([blas, cv2.getNumThreads()]))\n"
)
SETTINGS = ("OPENBLAS_NUM_THREADS", "OPENCV_FOR_THREADS_NUM", "OMP_NUM_THREADS")


def _threads(first: str, env: dict[str, str]) -> list:
    out = subprocess.run([sys.executable, "-c", PROBE, first], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_one_blas_and_one_opencv_thread_after_importing_pipeline() -> None:
    env = {k: v for k, v in os.environ.items() if k not in SETTINGS}
    blas, opencv = _threads("pipeline", env)  # OpenCV's wheel brings an OpenBLAS of its own
    assert blas and set(blas) == {1} and opencv == 1


def test_the_users_settings_win() -> None:
    env = {k: v for k, v in os.environ.items() if k not in SETTINGS}
    env |= {"OPENBLAS_NUM_THREADS": "2", "OPENCV_FOR_THREADS_NUM": "2"}
    blas, opencv = _threads("pipeline", env)
    assert [blas, opencv] == _threads("numpy", env) and set(blas) == {2} and opencv == 2
