#!/usr/bin/env bash
# Perception trained on degraded images (train-planner --degrade): the planner alone at delay 2, K = 5,
# on every task, under the DynBench table's image conditions and on its seeds (the table's protocol,
# paired): the headline recipe with --degrade DEGRADE, and the no-flow planner with it (does the motion
# stream help under degradation?); blink also with --hold-dark-frames; and the clean cost at delay 0
# (EPISODES0 a task, benchmarks/planner_recipe.sh's evaluation). The full planner with --degrade is
# trained with each of TRAIN_SEEDS (train-planner --seed; seed s > 0 in folders named full_degrade-sS).
# The clean-trained planner is WORK/planner_full where it exists (swept here too); otherwise the committed
# evaluations of the same recipe on the same seeds stand in for it: the table's
# (benchmarks/results/eval_table_default) and the recipe's at delay 0 (planner_recipe/defaults_full).
#   experiments/robust_perception.sh WORK   (WORK: a benchmarks/planner_recipe.sh folder; its
#   demonstrations and flow are made first where missing)
#   (DEGRADE=0.5 EPISODES=10 EPISODES0=50 SEED=0 TRAIN_SEEDS="0 1" WORKERS=2
#    RESULTS=experiments/results/robust_perception from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, $D, $PY
SRC=${1:?usage: experiments/robust_perception.sh WORK}
DEGRADE=${DEGRADE:-0.5}
EPISODES=${EPISODES:-10}
EPISODES0=${EPISODES0:-50}
SEED=${SEED:-0}
TRAIN_SEEDS=${TRAIN_SEEDS:-0 1}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-experiments/results/robust_perception}
OUT=$SRC/robust_perception
mkdir -p "$OUT" "$RESULTS"
TIMES=$OUT/timing.jsonl  # lib.sh's timed: a line per stage, its log at $WORK/NAME.log
WORK=$OUT
CONDITIONS=(occlusion=0.2 occlusion=0.5 occlusion=0.7 low-light high-light noise blink)

done_ "$SRC/flow" || timed demos_and_flow env TRAIN=0 WORKERS="$WORKERS" benchmarks/planner_recipe.sh "$SRC"
train() {  # train VARIANT [SEED]: the cpu-preset planner of that variant with --degrade, on SRC's data
  local seed=${2:-0} name=planner_$1_degrade
  [ "$seed" = 0 ] || name=$name-s$seed
  done_ "$OUT/$name" || timed "$name" $D train-planner --data "$SRC/flow" --preset cpu --variant "$1" \
    --degrade "$DEGRADE" --seed "$seed" --cache-dir "$SRC/cache" --out "$OUT/$name" --resume
}
evaluate() {  # evaluate PLANNER NAME DELAY EPISODES [eval options]
  local planner=$1 name=$2 delay=$3 episodes=$4 method
  shift 4
  method=$($PY -c "import json, sys; from dsdyn.runtime.closed_loop import planner_alone
print(planner_alone(json.load(open(sys.argv[1]))['variant']))" "$planner/model/config.json")
  [ -f "$OUT/$name/results.json" ] || timed "eval_${name//\//_}" $D eval --method "$method" \
    --planner "$planner" --tasks all --episodes "$episodes" --delay "$delay" --execute 5 --seed "$SEED" \
    --workers "$WORKERS" --out "$OUT/$name" --resume "$@"
}
sweep() {  # sweep NAME PLANNER: clean and every condition at delay 2 (and blink with the hold)
  evaluate "$2" "$1/clean" 2 "$EPISODES"
  for c in "${CONDITIONS[@]}"; do evaluate "$2" "$1/$c" 2 "$EPISODES" --perturb "$c"; done
  [ "$1" = no-flow_degrade ] || evaluate "$2" "$1/blink_hold" 2 "$EPISODES" --perturb blink --hold-dark-frames
}
summary() { $PY experiments/robust_perception.py "$OUT" "$RESULTS" && cp "$TIMES" "$RESULTS/timing.jsonl"; }
# in the order that answers the most first: degraded training against clean and its clean cost,
# then the motion stream's part
train full
sweep full_degrade "$OUT/planner_full_degrade"
evaluate "$OUT/planner_full_degrade" full_degrade/clean_d0 0 "$EPISODES0"
if [ -d "$SRC/planner_full" ]; then
  sweep full "$SRC/planner_full"
  evaluate "$SRC/planner_full" full/clean_d0 0 "$EPISODES0"
fi
summary
train no-flow
sweep no-flow_degrade "$OUT/planner_no-flow_degrade"
summary
for s in $TRAIN_SEEDS; do  # the degraded full planner's other training seeds
  [ "$s" = 0 ] && continue
  train full "$s"
  sweep "full_degrade-s$s" "$OUT/planner_full_degrade-s$s"
  evaluate "$OUT/planner_full_degrade-s$s" "full_degrade-s$s/clean_d0" 0 "$EPISODES0"
  summary
done
