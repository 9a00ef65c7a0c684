#!/usr/bin/env bash
# `make bench`: every benchmark in its short form (drop --quick inside a script for the full run).
# Figures and what they mean: docs/status.md. The pytorch_mppi peer of bench_planner needs
# `pip install -r requirements-bench.txt` first, and is skipped with a message otherwise.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
for bench in model plant mock bridge observers planner controller graph; do
  echo "== bench/bench_${bench}.py --quick"
  python "bench/bench_${bench}.py" --quick
done
