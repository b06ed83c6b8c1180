#!/usr/bin/env bash
# Structured-light perception (issue 6): pose accuracy at σ = 0.5 px feature noise (pipe and channel
# walls, IMU-aided plane choice, partial-arc flags), the same end to end on rendered frames, and the
# time per frame of features + pose and of the renderer — on ONE core (taskset, single-threaded XLA
# and OpenCV). One JSON line, appended to benchmarks/results/.
# Usage: benchmarks/perception.sh [options of `mauv bench perception`]
set -euo pipefail
cd "$(dirname "$0")/.."
out="benchmarks/results/perception-$(date +%Y-%m-%d)-$(hostname).jsonl"
XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" OMP_NUM_THREADS=1 \
  taskset -c 0 .venv/bin/mauv bench perception --json "$@" | tee -a "$out"
echo "appended to $out" >&2
