#!/usr/bin/env bash
# The paper's slow stream on the state track (resumable): chunks of H = 16 executed K = 10 steps open loop
# (3 Hz at 30 Hz control) against the table's H = 8, K = 5, the planner alone, TRAIN_SEEDS training seeds,
# on the same seeds. Shares benchmarks/motion_certificate.sh's WORK: its v1 demonstrations and its
# H = 8 planners and their evaluations (made here when missing). benchmarks/paired_runs.py pairs
# them into benchmarks/results/execution_horizon/ (and chunk/, execute/: the chunk length and the execution
# horizon each alone, through the H = 16 planners run at K = 5 as well).
#   benchmarks/execution_horizon.sh WORK
#   (TRAIN_SEEDS="0 1 2" DEMOS=200 EPISODES=20 DELAYS=0,2,4 SPLIT=dev from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: benchmarks/execution_horizon.sh WORK}
TRAIN_SEEDS=${TRAIN_SEEDS:-0 1 2}
w=$WORK/v1
mkdir -p "$w"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh
export OMP_NUM_THREADS=1

done_ "$w/demos" || timed v1-demos $D generate-demos --task all --episodes "${DEMOS:-200}" \
  --cameras none --action-noise 0.3 --out "$w/demos" --workers 2 --resume
evaluate() {  # evaluate PLANNER K OUT
  queue "$3" "$1" -- timed "v1-$(basename "$3")" $D eval --method dsdyn-no-refiner --planner "$1" --tasks all \
    --episodes "${EPISODES:-20}" --delay "${DELAYS:-0,2,4}" --execute "$2" --split "${SPLIT:-dev}" --out "$3" --resume
}
for seed in $TRAIN_SEEDS; do
  queue "$w/seeing_s$seed" "$w/demos" -- timed "v1-seeing_s$seed" $D train-planner --inputs state \
    --data "$w/demos" --out "$w/seeing_s$seed" --seed "$seed" --rollout-every 0 --resume
  queue "$w/h16_s$seed" "$w/demos" -- timed "v1-h16_s$seed" $D train-planner --inputs state --horizon 16 \
    --data "$w/demos" --out "$w/h16_s$seed" --seed "$seed" --rollout-every 0 --resume
  evaluate "$w/seeing_s$seed" 5 "$w/eval_seeing_s$seed"
  evaluate "$w/h16_s$seed" 10 "$w/eval_h16_k10_s$seed"
  evaluate "$w/h16_s$seed" 5 "$w/eval_h16_k5_s$seed"  # the longer chunk alone, executed as the table does
done
run_queue 2
res=${RESULTS:-benchmarks/results/execution_horizon}
$PY benchmarks/paired_runs.py "$w" h16_k10 seeing --results "$res" \
  --title "The paper's slow stream on state: chunks of 16 executed 10 steps (h16_k10) against 8 and 5 (seeing)"
$PY benchmarks/paired_runs.py "$w" h16_k5 seeing --results "$res/chunk" \
  --title "Chunks of 16 executed 5 steps (h16_k5) against chunks of 8 executed 5 (seeing): the chunk length alone"
$PY benchmarks/paired_runs.py "$w" h16_k10 h16_k5 --results "$res/execute" \
  --title "Chunks of 16 executed 10 steps (h16_k10) against 5 (h16_k5): the execution horizon alone"
