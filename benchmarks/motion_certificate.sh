#!/usr/bin/env bash
# DynBench's certificate that motion matters, on the state track (resumable): for each DynBench version,
# the state planner reading the objects' velocities against the same planner blind to them
# (`train-planner --no-object-velocities`: positions at one instant only), TRAIN_SEEDS training seeds each,
# both evaluated alone on the same seeds; benchmarks/paired_runs.py pairs them into
# benchmarks/results/motion_certificate/<version>/. A benchmark that needs motion perception costs the blind planner.
#   benchmarks/motion_certificate.sh WORK
#   (VERSIONS="v0 v1" TRAIN_SEEDS="0 1 2" DEMOS=200 EPISODES=20 DELAYS=0,2,4 EXECUTE=5 SPLIT=dev
#    RESULTS=benchmarks/results/motion_certificate from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: benchmarks/motion_certificate.sh WORK}
VERSIONS=${VERSIONS:-v0 v1}
TRAIN_SEEDS=${TRAIN_SEEDS:-0 1 2}
mkdir -p "$WORK"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh
export OMP_NUM_THREADS=1  # two single-threaded jobs at a time use the two cores best

for v in $VERSIONS; do
  w=$WORK/$v
  mkdir -p "$w"
  # The latency study's demonstrations: no cameras, DART noise 0.3.
  done_ "$w/demos" || timed "$v-demos" $D generate-demos --task "all-$v" --episodes "${DEMOS:-200}" \
    --cameras none --action-noise 0.3 --out "$w/demos" --workers 2 --resume
  for seed in $TRAIN_SEEDS; do
    queue "$w/seeing_s$seed" "$w/demos" -- timed "$v-seeing_s$seed" $D train-planner --inputs state --data "$w/demos" \
      --out "$w/seeing_s$seed" --seed "$seed" --rollout-every 0 --resume
    queue "$w/blind_s$seed" "$w/demos" -- timed "$v-blind_s$seed" $D train-planner --inputs state --no-object-velocities \
      --data "$w/demos" --out "$w/blind_s$seed" --seed "$seed" --rollout-every 0 --resume
    for p in seeing blind; do
      queue "$w/eval_${p}_s$seed" "$w/${p}_s$seed" -- timed "$v-eval_${p}_s$seed" $D eval --method dsdyn-no-refiner \
        --planner "$w/${p}_s$seed" --tasks "all-$v" --episodes "${EPISODES:-20}" --delay "${DELAYS:-0,2,4}" \
        --execute "${EXECUTE:-5}" --split "${SPLIT:-dev}" --out "$w/eval_${p}_s$seed" --resume
    done
  done
done
run_queue 2
for v in $VERSIONS; do
  $PY benchmarks/paired_runs.py "$WORK/$v" seeing blind --results "${RESULTS:-benchmarks/results/motion_certificate}/$v" \
    --title "Does DynBench $v need motion? The state planner with the objects' velocities (seeing) and without (blind)"
done
