#!/usr/bin/env bash
# Does a perception trained with whole camera views blanked (train-planner --degrade-drop) read the
# objects from the other view when eval's box hides part of one? The default recipe's planner with
# --degrade-drop DROP (everything else the default's: benchmarks/planner_recipe.sh's cpu preset, the
# same cache and seed), alone at delay 2, K = 5, on the DynBench table's seeds, clean and under the
# table's occlusion conditions, paired with the default planner's runs in the table (WORK/eval).
#   experiments/camera_drop.sh WORK   (WORK: the table's folder with planner_full and eval_table.sh's runs)
#   (DROP=0.3 SEED=0 EPISODES=10 RESULTS=experiments/results/camera_drop from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/camera_drop.sh WORK}
DROP=${DROP:-0.3}
SEED=${SEED:-0}
EPISODES=${EPISODES:-10}
RESULTS=${RESULTS:-experiments/results/camera_drop}
PLANNER=$WORK/planner_drop$DROP-s$SEED
OUT=$WORK/camera_drop/drop$DROP-s$SEED
D=.venv/bin/dsdyn
mkdir -p "$OUT"
[ -f "$PLANNER/manifest.json" ] || $D train-planner --data "$WORK/flow" --out "$PLANNER" --preset cpu --variant full --head estimate \
  --cache-dir "$WORK/cache" --seed "$SEED" --set degrade_drop="$DROP" --resume
for c in clean occlusion=0.2 occlusion=0.5 occlusion=0.7 target-occlusion=0.5; do
  perturb=()
  [ "$c" = clean ] || perturb=(--perturb "$c")
  [ -f "$OUT/$c/results.json" ] || $D eval --method dsdyn-no-refiner --planner "$PLANNER" --tasks all \
    --episodes "$EPISODES" --delay 2 --execute 5 --workers 2 --out "$OUT/$c" --resume ${perturb[@]+"${perturb[@]}"}
done
.venv/bin/python experiments/camera_drop.py "$OUT" "$WORK/eval" "$PLANNER" "$RESULTS/drop$DROP-s$SEED.json"
