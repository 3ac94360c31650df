#!/usr/bin/env bash
# Makes (or reuses) the Python venv the scripts' checks run in, with scripts/requirements-py.txt
# installed, and prints its python's path.
#
#   scripts/py_venv.sh [VENV_DIR]     (default: target/py-venv)
#
# Needs python3 ≥ 3.11 (tomllib) with venv, and glibc ≥ 2.34 (the iceoryx2 wheel).
set -euo pipefail
cd "$(dirname "$0")/.."

venv=${1:-target/py-venv}
# Tests that need the venv may call this side by side: one makes or completes it at a time.
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv" >&2
fi
if ! "$venv/bin/python" -c 'import iceoryx2, numpy, hdrh, zenoh, casadi, scipy' 2>/dev/null; then
    "$venv/bin/pip" install --quiet -r scripts/requirements-py.txt >&2
fi
echo "$venv/bin/python"
