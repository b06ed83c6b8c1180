#!/usr/bin/env bash
# Pipe-network mission (issue 5): the default lab mission with r1 (acceptance metrics, real-time factor
# of the whole SITL loop) and a vmapped batch of missions with ±10 % damping / added-mass errors.
# One JSON line, appended to benchmarks/results/.
# Usage: benchmarks/mission.sh [--batch N] [other options of `mauv bench mission`]
set -euo pipefail
cd "$(dirname "$0")/.."
out="benchmarks/results/mission-$(date +%Y-%m-%d)-$(hostname).jsonl"
.venv/bin/mauv bench mission --json "$@" | tee -a "$out"
echo "appended to $out" >&2
