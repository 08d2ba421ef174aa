#!/usr/bin/env bash
# How much DART noise the demonstrations should carry, resumable: the base planner (no flow, no time
# shift; run as pi05, synchronous, delay 0, 50 evaluation seeds per task) on 100 demonstrations per task
# recorded at each noise level of NOISES (the executed joint deltas get Gaussian noise of that fraction
# of their bound; the labels stay the expert's), then the levels compared pairwise on the same seeds
# (dsdyn eval compare) against the first one.
#   experiments/demo_noise.sh WORK state   the planner on object state (minutes): WORK/{demos,planner,eval}_N
#   experiments/demo_noise.sh WORK image   benchmarks/planner_recipe.sh WORK/image_N base with NOISE=N
#                                         (about 35 minutes a level on 2 cores)
# Results: experiments/results/demo_noise/TRACK/ (compare_N.json: level N against the first, per task);
# the image track's evaluations also land in benchmarks/results/planner_recipe/base_noiseN/.
#   (NOISES="0.3 0.6" WORKERS=1 for the state track from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/demo_noise.sh WORK state|image}
TRACK=${2:?usage: experiments/demo_noise.sh WORK state|image}
read -r -a noises <<<"${NOISES:-0.3 0.6}"
WORKERS=${WORKERS:-1}
RES=experiments/results/demo_noise/$TRACK
source benchmarks/lib.sh
mkdir -p "$WORK" "$RES"
TIMES=$WORK/timing_$TRACK.jsonl

for n in "${noises[@]}"; do
  case $TRACK in
    state)
      done_ "$WORK/demos_$n" || timed "demos_$n" $D generate-demos --task all --episodes 100 --cameras none \
        --action-noise "$n" --out "$WORK/demos_$n" --workers "$WORKERS" --resume
      done_ "$WORK/planner_$n" || timed "planner_$n" $D train-planner --inputs state --variant base \
        --data "$WORK/demos_$n" --out "$WORK/planner_$n" --resume
      done_ "$WORK/eval_$n" || timed "eval_$n" $D eval --method pi05 --planner "$WORK/planner_$n" --tasks all \
        --episodes 50 --delay 0 --execute 0 --workers "$WORKERS" --out "$WORK/eval_$n" --resume
      ;;
    image)
      NOISE=$n RESULTS=benchmarks/results/planner_recipe/base_noise$n benchmarks/planner_recipe.sh "$WORK/image_$n" base
      ;;
    *) echo "TRACK is state or image, not $TRACK" >&2; exit 1 ;;
  esac
done
evals() { [ "$TRACK" = state ] && echo "$WORK/eval_$1" || echo "$WORK/image_$1/eval_base"; }
for n in "${noises[@]:1}"; do
  $D eval compare "$(evals "$n")" "$(evals "${noises[0]}")" --out "$RES/compare_$n.json"
done
