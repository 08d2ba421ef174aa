#!/usr/bin/env bash
# The Res-Refiner measured on one task: RL (RLPD), SFT and scratch runs with the
# cpu preset on the planner of experiments/planner_validation.py (full variant, 30 demos per task), then
# dsdyn-no-refiner vs dsdyn-rl vs dsdyn-sft, 50 trials each at the training delay.
#   experiments/refiner_eval.sh [WORK=data/bench_planner]
#   (TASK, STEPS, SCRATCH_STEPS, DELAY, EPISODES from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, $D, $PY
WORK=${1:-data/bench_planner}
TASK=${TASK:-dynamic_drop}
STEPS=${STEPS:-4000}
DELAY=${DELAY:-2}
EPISODES=${EPISODES:-50}
OUT=data/refiner_bench/$TASK
RES=benchmarks/results/refiner_$TASK
COMMON=(--task "$TASK" --demos "$WORK/demos" --delay "$DELAY" --execute 5 --eval-every 1000 --eval-episodes 10)
# Each stage resumes (a finished one is kept), so the script can be rerun after a kill.
done_ "$OUT/rl" || $D train-refiner --planner "$WORK/planner_full" "${COMMON[@]}" --mode rl --inputs images \
  --env-steps "$STEPS" --out "$OUT/rl" --resume
done_ "$OUT/sft" || $D train-refiner --planner "$WORK/planner_full" "${COMMON[@]}" --mode sft --inputs images --sft-steps 2000 \
  --out "$OUT/sft" --resume
EVAL=(--planner "$WORK/planner_full" --tasks "$TASK" --episodes "$EPISODES" --delay "$DELAY" --execute 5 --workers 2)
$D eval --method dsdyn-no-refiner "${EVAL[@]}" --out "$OUT/eval_no_refiner" --resume
$D eval --method dsdyn-rl --refiner "$OUT/rl" "${EVAL[@]}" --out "$OUT/eval_dsdyn" --resume
$D eval --method dsdyn-sft --refiner "$OUT/sft" "${EVAL[@]}" --out "$OUT/eval_sft" --resume
done_ "$OUT/scratch" || $D train-refiner "${COMMON[@]}" --mode scratch --inputs images --env-steps "${SCRATCH_STEPS:-$STEPS}" \
  --out "$OUT/scratch" --resume
$D eval report "$OUT/eval_no_refiner" "$OUT/eval_dsdyn" "$OUT/eval_sft" --out "$RES" --overwrite
.venv/bin/python benchmarks/refiner_curves.py "$RES" "$OUT/rl" "$OUT/scratch" "$OUT/sft"
for m in no_refiner dsdyn sft; do
  .venv/bin/python -c "import json,sys; r=json.load(open('$OUT/eval_$m/results.json')); r.pop('episodes'); json.dump(r, sys.stdout, indent=1)" \
    > "$RES/eval_$m.json"
done
