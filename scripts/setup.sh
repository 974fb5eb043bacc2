#!/usr/bin/env bash
# Create .venv (once) and install armpipe with its dev tools. Safe to run again: it only installs what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--with-browser" ]; then bash scripts/install_chromium.sh; fi
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
# Every dependency at the version it was tested with (constraints.txt; regenerate with scripts/lock.sh).
# torch is pinned to the CPU build that lies on these machines (torch==2.13.0 in pyproject.toml).
# The build backend's notes (setuptools' "Editable installation" banner on every editable install) go to a log,
# shown only when the install fails.
if ! .venv/bin/pip install -q -c constraints.txt -e '.[dev]' 2> .venv/setup-pip.log; then
  cat .venv/setup-pip.log >&2
  exit 1
fi
# LeRobot (export lerobot and its test) beside the pinned torch: --no-deps installs, see the script.
bash scripts/install_lerobot.sh
# An editable install leaves armpipe's own modules uncompiled, and where PYTHONDONTWRITEBYTECODE is set (as on
# these machines) every command would compile them again (about 0.1-0.3 s of each run's start-up). Compiled
# here once; a module edited later is recompiled from its newer source as usual (timestamp-checked .pyc).
.venv/bin/python -m compileall -q pipeline
