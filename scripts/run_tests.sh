#!/usr/bin/env bash
# The test command behind `make test` (and so behind .ci/run): lint, format check, strict type
# check of the ROS-free core, then pytest over the whole tree. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PYTHONUNBUFFERED=1
echo "== ruff check"; ruff check .
echo "== ruff format --check"; ruff format --check .
echo "== mypy --strict (ROS-free core)"; mypy
# A fresh clone has no numba cache: fill it once, so no node test starts by compiling.
echo "== numba kernels"; python -m contiro_bringup.warmup
echo "== pytest"; python -m pytest "$@"
