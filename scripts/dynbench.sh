#!/usr/bin/env bash
# The whole DynBench benchmark from nothing, cpu preset: the planner recipe's demonstrations, flow and
# planner variants, the RL and SFT Res-Refiners on the full planner, every method over the delay sweep,
# the degraded-image runs at delay 2 and the summary. It sets up the venv, then runs
# benchmarks/eval_table.sh (the one definition of the table) on WORK_DIR.
#
#   scripts/dynbench.sh [WORK_DIR=data/dynbench]
#   EPISODES=10 REFINER_STEPS=8000 VARIANTS="full no-future no-flow base" SLOTS=2 scripts/dynbench.sh
#
# Every stage resumes where a killed run stopped; SLOTS stages run at once (eval_table.sh). The time each
# stage took on 2 CPU cores, and the cheaper settings, are in docs/experiments.md (DynBench results).
set -euo pipefail
cd "$(dirname "$0")/.."
make setup >/dev/null
WORK=${1:-data/dynbench}
OUT=${OUT:-$WORK/eval_table} RES=${RES:-$WORK/results} benchmarks/eval_table.sh "$WORK"
echo "summary: ${RES:-$WORK/results}/summary.md, report: ${RES:-$WORK/results}/report/report.md"
