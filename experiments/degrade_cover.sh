#!/usr/bin/env bash
# Occluders over the objects in perception training (train-planner --degrade-cover): the default
# recipe's planner with and without them, alone (dsdyn-no-refiner) at delay 2, K = 5, on every task,
# under the DynBench table's image conditions, target-occlusion (held out: its box is not the
# training's ellipses) and blink with --hold-dark-frames, paired on the same seeds; and the clean cost
# at delay 0 (EPISODES0 a task).
#   experiments/degrade_cover.sh WORK   (WORK: a benchmarks/planner_recipe.sh folder with its flow)
#   (COVER=0.5 TRAIN_SEEDS="0" SEED=0 EPISODES=10 EPISODES0=50 WORKERS=2
#    RESULTS=experiments/results/degrade_cover from the environment)
# Training seed 0 without cover is WORK/planner_full (the recipe's planner, the same defaults) where it
# exists; every other planner is trained here, in WORK/degrade_cover. Each finished stage is skipped.
# Writes RESULTS/seed$SEED.json and .md (experiments/degrade_cover.py).
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, $D, $PY
SRC=${1:?usage: experiments/degrade_cover.sh WORK}
COVER=${COVER:-0.5}
TRAIN_SEEDS=${TRAIN_SEEDS:-0}
SEED=${SEED:-0}
EPISODES=${EPISODES:-10}
EPISODES0=${EPISODES0:-50}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-experiments/results/degrade_cover}
OUT=$SRC/degrade_cover
mkdir -p "$OUT" "$RESULTS"
TIMES=$OUT/timing.jsonl
WORK=$OUT
CONDITIONS=(target-occlusion=0.2 target-occlusion=0.5 target-occlusion=0.7 occlusion=0.2 occlusion=0.5
  occlusion=0.7 low-light high-light noise blink)

train() {  # train NAME COVER SEED: the cpu-preset planner (the recipe's defaults) with --degrade-cover
  done_ "$OUT/$1" || timed "$1" $D train-planner --data "$SRC/flow" --preset cpu --set degrade_cover="$2" \
    --seed "$3" --cache-dir "$SRC/cache" --out "$OUT/$1" --resume
}
evaluate() {  # evaluate PLANNER NAME DELAY EPISODES [eval options]
  local planner=$1 name=$2 delay=$3 episodes=$4
  shift 4
  [ -f "$OUT/$name/results.json" ] || timed "eval_${name//\//_}" $D eval --method dsdyn-no-refiner \
    --planner "$planner" --tasks all --episodes "$episodes" --delay "$delay" --execute 5 --seed "$SEED" \
    --workers "$WORKERS" --out "$OUT/$name" --resume "$@"
}
sweep() {  # sweep NAME PLANNER: every condition at delay 2, blink with the hold, clean at delay 0
  local at=eval_seed$SEED/$1 c
  evaluate "$2" "$at/clean" 2 "$EPISODES"
  for c in "${CONDITIONS[@]}"; do evaluate "$2" "$at/$c" 2 "$EPISODES" --perturb "$c"; done
  evaluate "$2" "$at/blink_hold" 2 "$EPISODES" --perturb blink --hold-dark-frames
  evaluate "$2" "$at/clean_d0" 0 "$EPISODES0"
}
for s in $TRAIN_SEEDS; do
  cover=planner_cover$COVER-s$s base=planner_base-s$s
  train "$cover" "$COVER" "$s"
  sweep "$cover" "$OUT/$cover"
  if [ "$s" = 0 ] && [ -d "$SRC/planner_full" ]; then
    sweep "$base" "$SRC/planner_full"
  else
    train "$base" 0 "$s"
    sweep "$base" "$OUT/$base"
  fi
done
$PY experiments/degrade_cover.py "$OUT/eval_seed$SEED" "$RESULTS/seed$SEED" \
  "COVER=$COVER TRAIN_SEEDS=\"$TRAIN_SEEDS\" SEED=$SEED experiments/degrade_cover.sh $SRC"
cp "$TIMES" "$RESULTS/timing.jsonl"
