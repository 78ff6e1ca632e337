#!/usr/bin/env bash
# Set up everything lbds needs on a fresh Debian machine: system packages, a virtual environment
# in .venv with the pinned versions of requirements.txt, and lbds with its test and docs tools
# installed into it (editable). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")"

PYTHON=${PYTHON:-python3}
# System packages (Debian): venv/pip for Debian's python3, Aravis and its fake GigE Vision camera,
# and what PyGObject needs to build. The script does nothing when all are installed.
if command -v apt-get >/dev/null; then
  bash .ci/install-system-packages
else
  echo "setup: no apt-get here; install the packages listed in .ci/install-system-packages" >&2
fi

"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
  echo "setup: lbds needs Python 3.11 or newer ($PYTHON is $("$PYTHON" --version))" >&2
  exit 1
}

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# Exactly the versions in requirements.txt (every package pinned with its hashes: the versions CI
# passed with, so the same seed gives the same bytes; the extras test, docs, aravis and harvesters
# included), then lbds itself without resolving anything.
# `.ci/lock` re-resolves the lock (`.ci/lock --upgrade` moves every pin to its newest release).
stamp=.venv/.lbds-installed
if [ ! -f "$stamp" ] || [ requirements.txt -nt "$stamp" ] || [ pyproject.toml -nt "$stamp" ] ||
  [ setup.sh -nt "$stamp" ]; then
  log=$(mktemp)
  trap 'rm -f "$log"' EXIT
  # pip's and setuptools' chatter (the editable install's notes) only when something fails
  { .venv/bin/python -m pip install --quiet --no-deps --require-hashes -r requirements.txt &&
    .venv/bin/python -m pip install --quiet --no-deps --no-build-isolation -e .; } >"$log" 2>&1 || {
    cat "$log" >&2
    echo "setup: pip failed (above)" >&2
    exit 1
  }
  .venv/bin/python -m pip check >/dev/null || {
    .venv/bin/python -m pip check >&2
    echo "setup: the packages in .venv do not fit together (above): remove .venv and run again" >&2
    exit 1
  }
  touch "$stamp"
fi
echo "setup: ready (.venv/bin/lbds $(.venv/bin/lbds --version | cut -d' ' -f2))"
