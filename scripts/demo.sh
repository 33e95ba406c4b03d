#!/usr/bin/env bash
# Run the demo on a fresh machine that has only Python 3.11: creates .venv, installs the
# package with all its extras (simulator, figures), compiles its kernels, simulates a clamped
# wire pushed near its middle and estimates the force from its shape.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$(command -v python3.11 || command -v python3)}"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[all]'
# Compile the kernels into the disk cache now (~35 s once; ~1 s when already done).
.venv/bin/ds2f-opt compile
MPLBACKEND=Agg .venv/bin/ds2f-opt demo "$@"
