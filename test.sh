#!/usr/bin/env bash
# Set everything up, then run the checks CI runs: ruff, mypy and the test suite.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy acquire dataset schemas tools
.venv/bin/pytest "$@"
