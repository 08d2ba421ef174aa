#!/usr/bin/env bash
# Does telling the time-shift planner its shift help? On state (resumable): demonstrations without
# cameras (DEMOS per task, DART noise NOISE) -> three MLP planners: base (no time shift), full (time
# shift 0..4) and full with --shift-input (told the shift d: the training sample's, or at run time the
# actions the state was rolled forward through) -> each alone, TRIALS per task on the evaluation seeds,
# at delay 0 (pi05 for base, dsdyn-no-refiner for the others) and at delay 4 (the full planners) ->
# paired comparisons (dsdyn eval compare) in RESULTS (default
# experiments/results/shift_input_state/).
#   experiments/shift_input_state.sh WORK
#   (DEMOS=200 NOISE=0.3 TRIALS=50 WORKERS=1 from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/shift_input_state.sh WORK}
DEMOS=${DEMOS:-200} NOISE=${NOISE:-0.3} TRIALS=${TRIALS:-50} WORKERS=${WORKERS:-1}
RES=${RESULTS:-experiments/results/shift_input_state}
mkdir -p "$WORK" "$RES"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh  # done_, timed, $D, $PY

done_ "$WORK/demos" || timed demos $D generate-demos --task all --episodes "$DEMOS" --cameras none \
  --action-noise "$NOISE" --out "$WORK/demos" --workers "$WORKERS" --resume
planner() {  # planner NAME VARIANT [train-planner options]
  local name=$1 variant=$2
  shift 2
  done_ "$WORK/planner_$name" || timed "planner_$name" $D train-planner --inputs state --variant "$variant" \
    --data "$WORK/demos" --out "$WORK/planner_$name" "$@" --resume
}
planner base base
planner full full
planner shift full --shift-input
evaluate() {  # evaluate NAME METHOD DELAY
  done_ "$WORK/eval_$1_d$3" || timed "eval_$1_d$3" $D eval --method "$2" --planner "$WORK/planner_$1" \
    --tasks all --episodes "$TRIALS" --delay "$3" --workers "$WORKERS" --out "$WORK/eval_$1_d$3" --resume
  cp "$WORK/eval_$1_d$3/results.json" "$RES/$1_d$3.json"
}
evaluate base pi05 0
for d in 0 4; do
  evaluate full dsdyn-no-refiner "$d"
  evaluate shift dsdyn-no-refiner "$d"
done
compare() { $D eval compare "$WORK/eval_$1" "$WORK/eval_$2" --out "$RES/compare_$1_vs_$2.json"; }
compare shift_d0 full_d0
compare full_d0 base_d0
compare shift_d0 base_d0
compare shift_d4 full_d4
cp "$TIMES" "$RES/timing.jsonl"
