#!/usr/bin/env bash
# Regenerate constraints.txt from .venv after adding or upgrading a dependency (and running the tests):
#   bash scripts/lock.sh
# It first installs the project so that a dependency newly named in pyproject.toml is in .venv, then writes the
# exact versions of armpipe[dev]'s dependency closure (scripts/lock.py). torch keeps pyproject's pin.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/pip install -q -e '.[dev]'
.venv/bin/python scripts/lock.py > constraints.txt.new
mv constraints.txt.new constraints.txt
echo "constraints.txt: $(grep -vc '^#' constraints.txt) pinned packages"
