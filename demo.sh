#!/usr/bin/env bash
# Set everything up, then run the whole chain on the virtual rig; outputs land in demo-out/.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
.venv/bin/lbds demo --out demo-out "$@"
