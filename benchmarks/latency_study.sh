#!/usr/bin/env bash
# The latency study on state: the paper's Kinetix protocol, run on DynBench (resumable).
#
# Demonstrations without cameras (DEMOS per task) -> two MLP planners on state, with time shift
# (full) and without (base) -> five refiners on state: train-refiner's default (DAgger) on each planner,
# the paper's RL and SFT on the full one, RL from scratch -> every cell of the study evaluated by benchmarks/latency_study.py, which writes
# benchmarks/results/latency_study/ (results.json, report.md, PNG plots, timing.json).
# A finished stage is kept, so a killed run picks up where it stopped.
#   benchmarks/latency_study.sh WORK
#   (DEMOS=200 TRIALS=12 EXTRA_TRIALS=12 HORIZONS=2,4,6,8 WORKERS=2 REFINER_STEPS=5000 (RL's and scratch's;
#    DAgger's are the preset's) REFINER_DELAY=4
#    PLANNER_STEPS=<preset> RESULTS=benchmarks/results/latency_study SPLIT=test (eval's --split: dev where a
#    recipe is being chosen) from the environment; TRIALS per
#    task for the d-sweep, EXTRA_TRIALS for the K x d and speed cells, HORIZONS the fixed K beside max(d, 1))
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: benchmarks/latency_study.sh WORK}
DEMOS=${DEMOS:-200}
WORKERS=${WORKERS:-2}
REFINER_STEPS=${REFINER_STEPS:-5000}
REFINER_DELAY=${REFINER_DELAY:-4}
mkdir -p "$WORK"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh
export STUDY_START=${STUDY_START:-$(date +%s)}  # the report gives this invocation's wall time
export OMP_NUM_THREADS=1  # two single-threaded jobs at a time use the two cores best

done_ "$WORK/demos" || timed demos $D generate-demos --task all --episodes "$DEMOS" --cameras none \
  --action-noise 0.3 --out "$WORK/demos" --workers "$WORKERS" --resume

steps=()
[ -n "${PLANNER_STEPS:-}" ] && steps=(--steps "$PLANNER_STEPS")
for variant in full base; do  # the two planners train side by side, one core each
  done_ "$WORK/planner_$variant" || timed "planner_$variant" $D train-planner --inputs state --variant "$variant" \
    --data "$WORK/demos" --out "$WORK/planner_$variant" "${steps[@]}" --resume &
done
wait

refiner() {  # refiner NAME MODE PLANNER METHOD: DAgger with the preset's data and steps, the others the study's
  local planner=() budget=(--env-steps "$REFINER_STEPS" --max-demos 30 --eval-every 1000)
  [ "$3" = none ] || planner=(--planner "$WORK/planner_$3" --method "$4")
  [ "$2" = dagger ] && budget=(--eval-every 5000)  # its 40000 steps: a curve point every 5000
  done_ "$WORK/refiner_$1" || timed "refiner_$1" $D train-refiner --inputs state --mode "$2" "${planner[@]}" \
    --task all --demos "$WORK/demos" --out "$WORK/refiner_$1" --delay "$REFINER_DELAY" \
    --execute "$REFINER_DELAY" --eval-episodes 3 "${budget[@]}" --resume
}
refiner dagger dagger full dsdyn-no-refiner &
refiner dagger_base dagger base dsdyn-no-future &
wait
refiner rl rl full dsdyn-no-refiner &
refiner scratch scratch none - &
wait
refiner sft sft full dsdyn-no-refiner

$PY benchmarks/latency_study.py "$WORK" --trials "${TRIALS:-12}" --extra-trials "${EXTRA_TRIALS:-12}" \
  --horizons "${HORIZONS:-2,4,6,8}" --results "${RESULTS:-benchmarks/results/latency_study}" --workers "$WORKERS" \
  --split "${SPLIT:-test}"
