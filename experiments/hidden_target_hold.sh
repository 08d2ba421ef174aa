#!/usr/bin/env bash
# Does carrying the moving target's estimate while it is hidden help? The DynBench table's planner alone
# (dsdyn-no-refiner) at delay 2, K = 5, on the table's seeds, with eval --hold-hidden-target, clean and
# under each of CONDITIONS, paired with the table's own runs of the same planner without it
# (benchmarks/eval_table.sh's OUT/dsdyn-no-refiner, its delay-2 episodes, and
# OUT/robust/dsdyn-no-refiner/CONDITION). Summary: experiments/results/hidden_target_hold/summary.{json,md}.
#   experiments/hidden_target_hold.sh PLANNER TABLE_OUT
#   (CONDITIONS="occlusion=0.5 occlusion=0.7 target-occlusion=0.5" EPISODES=10 WORKERS=2
#    RESULTS=experiments/results/hidden_target_hold from the environment; the runs go to TABLE_OUT/hold/)
set -euo pipefail
cd "$(dirname "$0")/.."
PLANNER=${1:?usage: experiments/hidden_target_hold.sh PLANNER TABLE_OUT}
TABLE=${2:?usage: experiments/hidden_target_hold.sh PLANNER TABLE_OUT}
CONDITIONS=${CONDITIONS:-occlusion=0.5 occlusion=0.7 target-occlusion=0.5}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-experiments/results/hidden_target_hold}
D=.venv/bin/dsdyn
run() {  # run NAME [eval options]
  local name=$1
  shift
  [ -f "$TABLE/hold/$name/manifest.json" ] || $D eval --method dsdyn-no-refiner --planner "$PLANNER" \
    --tasks all --episodes "$EPISODES" --delay 2 --execute 5 --workers "$WORKERS" --hold-hidden-target \
    --out "$TABLE/hold/$name" --resume "$@"
}
run clean
for c in $CONDITIONS; do run "$c" --perturb "$c"; done
.venv/bin/python experiments/hidden_target_hold.py "$TABLE" "$RESULTS" clean $CONDITIONS
