#!/usr/bin/env bash
# Does carrying the moving target's estimate while it is hidden help? A planner alone (dsdyn-no-refiner)
# at delay 2, K = 5, on the DynBench table's seeds (eval --seed 0, EPISODES a task), with eval
# --hold-hidden-target, clean and under each of CONDITIONS, paired with runs of the same planner without
# it on the same episodes: BASELINES/clean and BASELINES/CONDITION (as experiments/degrade_cover.sh leaves
# them in WORK/degrade_cover/eval_seed0/planner_base-s0). Held runs go to OUT/CONDITION; the summary to
# RESULTS/summary.{json,md} (experiments/hidden_target_hold.py).
#   experiments/hidden_target_hold.sh PLANNER BASELINES OUT
#   (CONDITIONS="occlusion=0.5 occlusion=0.7 target-occlusion=0.5" EPISODES=10 WORKERS=2
#    RESULTS=experiments/results/hidden_target_hold from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
usage="usage: experiments/hidden_target_hold.sh PLANNER BASELINES OUT"
PLANNER=${1:?$usage}
BASELINES=${2:?$usage}
OUT=${3:?$usage}
CONDITIONS=${CONDITIONS:-occlusion=0.5 occlusion=0.7 target-occlusion=0.5}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-experiments/results/hidden_target_hold}
D=.venv/bin/dsdyn
run() {  # run NAME [eval options]
  local name=$1
  shift
  [ -f "$OUT/$name/manifest.json" ] || $D eval --method dsdyn-no-refiner --planner "$PLANNER" \
    --tasks all --episodes "$EPISODES" --delay 2 --execute 5 --workers "$WORKERS" --set hold_hidden_target=true \
    --out "$OUT/$name" --resume "$@"
}
run clean
for c in $CONDITIONS; do run "$c" --perturb "$c"; done
# shellcheck disable=SC2086  # CONDITIONS: a list
.venv/bin/python experiments/hidden_target_hold.py "$BASELINES" "$OUT" "$RESULTS" clean $CONDITIONS
