#!/usr/bin/env bash
# Does a Res-Refiner earn its place? On one full planner (the cpu
# preset of benchmarks/planner_recipe.sh), one refiner over all nine tasks at delay 2 for each of:
#   sft     supervised on the demonstrations' residual labels (expert minus planner)
#   sft-rl  RLPD started from the sft refiner (--init-from) with a BC anchor (--bc-weight BC_WEIGHT)
#   sft-rl-nobc  the same without the anchor
#   sft-rl-frozen  sft-rl with the sft encoder frozen (--freeze-encoder: the critic's loss would otherwise
#           move the features the sft actor was fitted on)
#   sft-rl-strong  sft-rl-frozen with a five times stronger anchor (--bc-weight STRONG_BC)
#   RUN-seedN  any of these with training seed N (sft-rl-strong-seed1: is a gain the recipe's or the seed's?)
#   rl      plain RLPD from a zero residual (the table's dsdyn)
# each evaluated like the table (delays 0..4, EPISODES a task and delay, the same seeds as the planner
# alone), then paired against the planner alone and, for the runs started from sft, against sft
# (dsdyn eval compare: overall, per task, per delay), how far those moved from sft
# (experiments/refiner_drift.py), and the learning curves (benchmarks/refiner_curves.py). Every stage
# resumes.
#   experiments/refiner_study.sh [PLANNERS=data/bench_planner]
#   (EPISODES=10 WORKERS=2 RL_STEPS=8000 SFT_STEPS=2000 BC_WEIGHT=0.4 STRONG_BC=2.0
#    RUNS="sft-rl sft-rl-frozen rl"
#    OUT=data/refiner_study RES=experiments/results/refiner_study from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, refiner_curves, $D, $PY
PLANNERS=${1:-data/bench_planner}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
RL_STEPS=${RL_STEPS:-8000}
SFT_STEPS=${SFT_STEPS:-2000}
BC_WEIGHT=${BC_WEIGHT:-0.4}
STRONG_BC=${STRONG_BC:-2.0}
RUNS=${RUNS:-sft-rl sft-rl-frozen rl}
OUT=${OUT:-data/refiner_study}
RES=${RES:-experiments/results/refiner_study}
mkdir -p "$OUT/eval" "$RES"
TIMES=$OUT/timing.jsonl
WORK=$OUT
PLANNER=$PLANNERS/planner_full

done_ "$PLANNER" || timed planner_full env EVAL=0 WORKERS="$WORKERS" RESULTS="$RES/planner" \
  benchmarks/planner_recipe.sh "$PLANNERS" full
REFINE=(--planner "$PLANNER" --task all --demos "$PLANNERS/demos" --delay 2 --execute 5 --inputs images
        --eval-every 2000 --eval-episodes 2)
evaluate() {  # evaluate NAME METHOD [eval options...]: the table's sweep at $OUT/eval/NAME
  local name=$1 method=$2
  shift 2
  done_ "$OUT/eval/$name" || timed "eval_$name" $D eval --method "$method" --planner "$PLANNER" "$@" \
    --tasks all --episodes "$EPISODES" --delay 0,1,2,3,4 --execute 5 --workers "$WORKERS" \
    --out "$OUT/eval/$name" --resume
}
compare() {  # compare NEW OLD: the paired difference, as Markdown and JSON under $RES
  $D eval compare "$OUT/eval/$1" "$OUT/eval/$2" --out "$RES/$1_vs_$2.json" \
    --md "$RES/$1_vs_$2.md"
}

done_ "$OUT/refiner_sft" || timed refiner_sft $D train-refiner "${REFINE[@]}" --mode sft \
  --sft-steps "$SFT_STEPS" --eval-every 1000 --out "$OUT/refiner_sft" --resume
evaluate no-refiner dsdyn-no-refiner
evaluate sft dsdyn-sft --refiner "$OUT/refiner_sft"
compare sft no-refiner
for run in $RUNS; do
  seed=0 recipe=$run  # RECIPE-seedN: the recipe with training seed N
  [[ $run =~ ^(.+)-seed([0-9]+)$ ]] && recipe=${BASH_REMATCH[1]} seed=${BASH_REMATCH[2]}
  case $recipe in
    sft-rl) start=(--init-from "$OUT/refiner_sft" --bc-weight "$BC_WEIGHT");;
    sft-rl-nobc) start=(--init-from "$OUT/refiner_sft" --bc-weight 0);;
    sft-rl-frozen) start=(--init-from "$OUT/refiner_sft" --bc-weight "$BC_WEIGHT" --freeze-encoder);;
    sft-rl-strong) start=(--init-from "$OUT/refiner_sft" --bc-weight "$STRONG_BC" --freeze-encoder);;
    rl) start=();;
    *) echo "unknown run $run: sft-rl, sft-rl-nobc, sft-rl-frozen, sft-rl-strong or rl (+ -seedN)" >&2
       exit 2;;
  esac
  done_ "$OUT/refiner_$run" || timed "refiner_$run" $D train-refiner "${REFINE[@]}" --mode rl "${start[@]}" \
    --seed "$seed" --env-steps "$RL_STEPS" --out "$OUT/refiner_$run" --resume
  evaluate "$run" dsdyn-rl --refiner "$OUT/refiner_$run"
  compare "$run" no-refiner
  if [ "$recipe" != rl ]; then  # started from sft: paired against it, and how far it moved from it
    compare "$run" sft
    $PY experiments/refiner_drift.py "$OUT/refiner_sft" "$OUT/refiner_$run" --out "$RES/drift_$run.json"
  fi
  refiner_curves "$OUT" "$RES"  # every refiner trained so far, in RUNS or not
done
$D eval report "$OUT"/eval/* --out "$RES/report" --overwrite
cp "$TIMES" "$RES/timing.jsonl"
