#!/usr/bin/env bash
# Set everything up, then run the checks CI runs: ruff, mypy, the layers contract, the docs site
# (a broken link, a missing page or a missing snippet fails it) and the tests.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy acquire dataset schemas tools
.venv/bin/lint-imports
site=$(mktemp -d)
trap 'rm -rf "$site"' EXIT
# NO_MKDOCS_2_WARNING: Material's banner about its end of life (May 2027), printed on every build
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --site-dir "$site"
.venv/bin/pytest "$@"
