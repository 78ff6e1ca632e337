#!/usr/bin/env bash
# Set everything up, then run the checks CI runs: ruff, mypy, the layers contract and the tests.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy acquire dataset schemas tools
.venv/bin/lint-imports
.venv/bin/pytest "$@"
