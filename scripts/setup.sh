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
# Installed with uv where uv can be installed (a fresh .venv here: 35 s against pip's 72 s, both byte-compiling
# what they install), else with pip: the same pinned versions either way. The wheels pip is configured to find
# locally (find-links: the CPU torch) are passed to uv; a uv install that fails, or that brings another torch
# than the CPU build, falls back to pip. The installers' notes (setuptools' "Editable installation" banner on
# every editable install) go to a log, shown only when the install fails.
: > .venv/setup-pip.log
cpu_torch() { .venv/bin/python -c "import sys, torch; sys.exit(torch.version.cuda is not None)" >> .venv/setup-pip.log 2>&1; }
install_with_uv() {
  .venv/bin/pip install -q "uv==0.13.15" >> .venv/setup-pip.log 2>&1 || return 1  # pinned, as the rest
  local links=() link
  for link in ${PIP_FIND_LINKS:-$(.venv/bin/pip config get global.find-links 2>/dev/null || true)}; do
    links+=(--find-links "$link")
  done
  .venv/bin/uv pip install -q --python .venv/bin/python --compile-bytecode ${links[@]+"${links[@]}"} -c constraints.txt \
    -e '.[dev]' >> .venv/setup-pip.log 2>&1 && cpu_torch
}
if ! install_with_uv; then
  echo "setup.sh: installing with pip (uv could not: see above)" >> .venv/setup-pip.log
  if ! .venv/bin/pip install -q -c constraints.txt -e '.[dev]' >> .venv/setup-pip.log 2>&1 \
    || { ! cpu_torch && ! .venv/bin/pip install -q --force-reinstall --no-deps -c constraints.txt torch \
      >> .venv/setup-pip.log 2>&1; }; then
    cat .venv/setup-pip.log >&2
    exit 1
  fi
fi
# LeRobot (export lerobot and its test) beside the pinned torch: --no-deps installs, see the script.
bash scripts/install_lerobot.sh
# An editable install leaves armpipe's own modules uncompiled, and where PYTHONDONTWRITEBYTECODE is set (as on
# these machines) every command would compile them again (about 0.1-0.3 s of each run's start-up). Compiled
# here once; a module edited later is recompiled from its newer source as usual (timestamp-checked .pyc).
.venv/bin/python -m compileall -q pipeline
