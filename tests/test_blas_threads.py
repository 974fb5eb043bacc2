"""Importing pipeline makes numpy's BLAS single-threaded (its spinning threads cost ingest CPU), unless the
user set OPENBLAS_NUM_THREADS."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = (
    "import json, sys\n"
    "if sys.argv[1] == 'pipeline':\n"
    "    import pipeline\n"
    "import numpy, threadpoolctl\n"
    "print(json.dumps([i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']))\n"
)


def _blas_threads(first: str, env: dict[str, str]) -> list[int]:
    out = subprocess.run([sys.executable, "-c", PROBE, first], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_one_blas_thread_after_importing_pipeline() -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    assert _blas_threads("pipeline", env) == [1]


def test_the_users_setting_wins() -> None:
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"} | {"OPENBLAS_NUM_THREADS": "2"}
    assert _blas_threads("pipeline", env) == _blas_threads("numpy", env)
