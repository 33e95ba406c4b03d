#!/usr/bin/env bash
# Run the test suite on a fresh machine that has only Python 3.11: creates .venv, installs the
# package with all its extras and the dev tools, compiles its kernels, lints, and runs pytest
# (fast default selection; pass -m "" for all).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$(command -v python3.11 || command -v python3)}"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[all,dev]'
# Compile the kernels into the disk cache now (~35 s once; ~1 s when already done).
.venv/bin/ds2f-opt compile
.venv/bin/python -m ruff check ds2f_opt tests benchmarks experiments
.venv/bin/python -m ruff format --check ds2f_opt tests benchmarks experiments
# pytest exits 5 when no test ran; set -e turns that into a failure.
MPLBACKEND=Agg MUJOCO_GL="${MUJOCO_GL:-egl}" .venv/bin/python -m pytest -q "$@"
