#!/usr/bin/env bash
# Set up everything lbds needs on a fresh Debian machine: system packages, a virtual environment
# in .venv, and lbds with its test tools installed into it (editable). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")"

PYTHON=${PYTHON:-python3}
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && SUDO="sudo"

# System packages. Debian's python3 ships without venv and pip; lbds needs nothing else yet.
need_apt=()
"$PYTHON" -c "import venv, ensurepip" 2>/dev/null || need_apt+=(python3-venv python3-pip)
if [ ${#need_apt[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${need_apt[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
  else
    echo "setup: $PYTHON lacks venv/ensurepip and there is no apt-get; install them" >&2
    exit 1
  fi
fi

"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
  echo "setup: lbds needs Python 3.11 or newer ($PYTHON is $("$PYTHON" --version))" >&2
  exit 1
}

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
stamp=.venv/.lbds-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ setup.sh -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e '.[test]'
  touch "$stamp"
fi
echo "setup: ready (.venv/bin/lbds $(.venv/bin/lbds --version | cut -d' ' -f2))"
