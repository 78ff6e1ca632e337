#!/usr/bin/env bash
# Set up everything lbds needs on a fresh Debian machine: system packages, a virtual environment
# in .venv, and lbds with its test tools installed into it (editable). Safe to run again.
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
stamp=.venv/.lbds-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ setup.sh -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e '.[test,aravis,harvesters]'
  touch "$stamp"
fi
echo "setup: ready (.venv/bin/lbds $(.venv/bin/lbds --version | cut -d' ' -f2))"
