#!/usr/bin/env bash
# Does the motion stream pay on images? The headline (full) planner against the no-flow one (VLASH), each
# alone, trained by the headline recipe on one DynBench version, TRAIN_SEEDS training seeds, evaluated
# on the same seeds; benchmarks/paired_runs.py pairs them into RESULTS (resumable).
#   benchmarks/motion_images.sh WORK
#   (TASKS=all TRAIN_SEEDS=0 DEMOS=100 EPISODES=20 DELAYS=0,2,4 SPLIT=dev
#    RESULTS=benchmarks/results/motion_images from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: benchmarks/motion_images.sh WORK}
TASKS=${TASKS:-all}
mkdir -p "$WORK"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh

done_ "$WORK/demos" || timed demos $D generate-demos --task "$TASKS" --episodes "${DEMOS:-100}" \
  --out "$WORK/demos" --workers 2 --resume
done_ "$WORK/flow" || timed flow $D extract-flow --in "$WORK/demos" --out "$WORK/flow" --workers 2 --resume
for seed in ${TRAIN_SEEDS:-0}; do
  for variant in full no-flow; do
    p=$WORK/planner_${variant}_s$seed
    done_ "$p" || timed "planner_${variant}_s$seed" $D train-planner --data "$WORK/flow" --out "$p" \
      --variant "$variant" --seed "$seed" --cache-dir "$WORK/cache" --resume
  done
  for pair in full:dsdyn-no-refiner no-flow:vlash; do
    variant=${pair%%:*} method=${pair#*:}
    out=$WORK/eval_${variant}_s$seed
    done_ "$out" || timed "eval_${variant}_s$seed" $D eval --method "$method" --planner "$WORK/planner_${variant}_s$seed" \
      --tasks "$TASKS" --episodes "${EPISODES:-20}" --delay "${DELAYS:-0,2,4}" --split "${SPLIT:-dev}" \
      --workers 2 --out "$out" --resume
  done
done
$PY benchmarks/paired_runs.py "$WORK" full no-flow --results "${RESULTS:-benchmarks/results/motion_images}" \
  --title "The motion stream on images: the flow planner (full) against the no-flow one (VLASH), each alone"
