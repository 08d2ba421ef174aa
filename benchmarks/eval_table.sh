#!/usr/bin/env bash
# The eval issue's table with the planners that exist on this machine: the cpu-preset planners of
# benchmarks/planner_validation.py (--variant full, base and no-flow; 30 demos per task, 3000 steps)
# under every execution scheme, every task, delays 0..4, EPISODES trials per task and delay (10: 50 per
# task). The other planner ablations need their own variants (about 9 min of training each) and are not
# in it; the refiner's rows come from benchmarks/refiner_eval.sh.
#   benchmarks/eval_table.sh [WORK=data/bench_planner]     (EPISODES, WORKERS from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/bench_planner}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
OUT=data/eval_table
RES=benchmarks/results/eval_table
D=.venv/bin/dsdyn
ARGS=(--tasks all --episodes "$EPISODES" --delay 0,1,2,3,4 --horizon 5 --workers "$WORKERS" --resume)
$D eval --method expert --tasks all --episodes $((EPISODES * 5)) --delay 0 --workers "$WORKERS" --out $OUT/expert --resume
for m in pi05 naive dynamicvla rtc; do
  $D eval --method $m --planner "$WORK/planner_base" "${ARGS[@]}" --out $OUT/$m
done
$D eval --method vlash --planner "$WORK/planner_no-flow" "${ARGS[@]}" --out $OUT/vlash
$D eval --method dsdyn-no-refiner --planner "$WORK/planner_full" "${ARGS[@]}" --out $OUT/dsdyn-no-refiner
runs=(expert pi05 naive dynamicvla rtc vlash dsdyn-no-refiner)
$D eval report "${runs[@]/#/$OUT/}" --out "$RES"
for m in "${runs[@]}"; do
  .venv/bin/python -c "import json,sys; r=json.load(open('$OUT/$m/results.json')); r.pop('episodes'); json.dump(r, sys.stdout, indent=1)" \
    > "$RES/$m.json"
done
