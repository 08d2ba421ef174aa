#!/usr/bin/env bash
# Does a change to the perception's training hold the planner under occlusion? The default recipe's
# planner with train-planner OPTIONS... (everything else the recipe's: the cpu preset, the same cache)
# against the default, each training seed of TRAIN_SEEDS, alone (dsdyn-no-refiner) at delay 2, K = 5,
# on every task on the DynBench table's seeds, clean and under CONDITIONS, paired on the same seeds
# against its own clean run (the robustness bar) and against the default of the same training seed.
#   experiments/perception_variant.sh WORK NAME OPTIONS...
#     (WORK: a benchmarks/planner_recipe.sh folder with its flow; NAME names the variant's planners)
#   (TRAIN_SEEDS="0" SEED=0 EPISODES=10 WORKERS=2 RESULTS=experiments/results/perception_variant
#    CONDITIONS="occlusion=0.2 occlusion=0.5 occlusion=0.7 target-occlusion=0.5" from the environment)
# Training seed 0 of the default is WORK/planner_full (the recipe's planner), trained there if missing;
# every other planner is trained in WORK/perception_variant. Each finished stage is skipped. Writes
# RESULTS/NAME-seed$SEED.json and .md (experiments/degrade_cover.py's summary).
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, $D, $PY
SRC=${1:?usage: experiments/perception_variant.sh WORK NAME OPTIONS...}
NAME=${2:?usage: experiments/perception_variant.sh WORK NAME OPTIONS...}
shift 2
OPTIONS=("$@")
TRAIN_SEEDS=${TRAIN_SEEDS:-0}
SEED=${SEED:-0}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-experiments/results/perception_variant}
read -ra CONDITIONS <<< "${CONDITIONS:-occlusion=0.2 occlusion=0.5 occlusion=0.7 target-occlusion=0.5}"
OUT=$SRC/perception_variant
mkdir -p "$OUT" "$RESULTS"
TIMES=$OUT/timing.jsonl
WORK=$OUT

train() {  # train FOLDER SEED [options]: the cpu-preset planner (the recipe's defaults) with the options
  local folder=$1 seed=$2
  shift 2
  done_ "$folder" || timed "train_$(basename "$folder")" $D train-planner --data "$SRC/flow" --preset cpu \
    --seed "$seed" --cache-dir "$SRC/cache" --out "$folder" --resume "$@"
}
sweep() {  # sweep NAME PLANNER: clean and every condition at delay 2
  local at=$OUT/eval_seed$SEED/$1 c
  for c in clean "${CONDITIONS[@]}"; do
    local perturb=()
    [ "$c" = clean ] || perturb=(--perturb "$c")
    [ -f "$at/$c/results.json" ] || timed "eval_$1_$c" $D eval --method dsdyn-no-refiner --planner "$2" \
      --tasks all --episodes "$EPISODES" --delay 2 --execute 5 --seed "$SEED" --workers "$WORKERS" \
      --out "$at/$c" --resume ${perturb[@]+"${perturb[@]}"}
  done
}
for s in $TRAIN_SEEDS; do
  base=$OUT/planner_base-s$s
  [ "$s" = 0 ] && base=$SRC/planner_full
  train "$base" "$s"
  sweep "planner_base-s$s" "$base"
  train "$OUT/planner_$NAME-s$s" "$s" "${OPTIONS[@]}"
  sweep "planner_$NAME-s$s" "$OUT/planner_$NAME-s$s"
done
$PY experiments/degrade_cover.py "$OUT/eval_seed$SEED" "$RESULTS/$NAME-seed$SEED" \
  "TRAIN_SEEDS=\"$TRAIN_SEEDS\" SEED=$SEED experiments/perception_variant.sh $SRC $NAME ${OPTIONS[*]}" \
  "The perception's training under occlusion: $NAME (${OPTIONS[*]})"
cp "$TIMES" "$RESULTS/timing.jsonl"
