#!/usr/bin/env bash
# A first, small closed-loop comparison (10 trials per task and delay, two tasks): the planners of
# experiments/planner_validation.py (full and base variants, cpu preset, 30 demos per task, 3000 steps)
# under each execution scheme. Not the table's protocol (>= 50 trials, every task and method).
#   experiments/planner_validation.py --variant full  &&  experiments/planner_validation.py --variant base
#   experiments/eval_preliminary.sh [WORK=data/bench_planner]
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/bench_planner}
OUT=data/prelim
TASKS=dynamic_drop,conveyor_pick
for m in pi05 naive dynamicvla rtc; do
  .venv/bin/dsdyn eval --method $m --planner "$WORK/planner_base" --tasks $TASKS --episodes 10 --delay 0,2,4 \
    --execute 5 --workers 2 --out $OUT/$m --overwrite
done
.venv/bin/dsdyn eval --method dsdyn --planner "$WORK/planner_full" --tasks $TASKS --episodes 10 --delay 0,2,4 \
  --execute 5 --workers 2 --out $OUT/dsdyn --overwrite
.venv/bin/dsdyn eval --method expert --tasks $TASKS --episodes 10 --delay 0 --out $OUT/expert --overwrite
.venv/bin/dsdyn eval report $OUT/expert $OUT/pi05 $OUT/naive $OUT/dynamicvla $OUT/rtc $OUT/dsdyn \
  --out experiments/results/eval_preliminary --overwrite
for m in expert pi05 naive dynamicvla rtc dsdyn; do
  python3 -c "import json,sys; r=json.load(open('$OUT/$m/results.json')); r.pop('episodes'); json.dump(r, sys.stdout, indent=1)" \
    > experiments/results/eval_preliminary/$m.json
done
