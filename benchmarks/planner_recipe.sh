#!/usr/bin/env bash
# The Flow-Planner recipe, resumable: demonstrations (DEMOS per task, DART noise NOISE) ->
# optical flow -> the cpu-preset planner of VARIANT (default full; HEAD=estimate by default: perception,
# then the state planner on its estimates; HEAD=transformer the first design) at WORK/planner_VARIANT -> the
# planner alone in closed loop (the method eval names for it: dsdyn-no-refiner for full, pi05 for
# base), delay 0, TRIALS per task on evaluation seeds. Results and stage times are copied to
# benchmarks/results/planner_recipe/VARIANT/ (HEAD_VARIANT/ for another head; results.json, report.md, metrics.jsonl, curves.png,
# timing.json). A finished stage is kept, so a killed run picks up where it stopped.
#   benchmarks/planner_recipe.sh WORK [VARIANT]
#   (DEMOS=100 TRIALS=50 WORKERS=2 EVAL=1 HEAD=estimate, and empty for train-planner's and generate-demos'
#   defaults: STEPS PERCEPTION_STEPS KEYPOINTS KEYPOINT_CAMERAS NOISE TASK_NOISE PERCEPTION_FROM RESULTS;
#   SHIFT_INPUT=1 / MOTION_VELOCITY=1 pass --shift-input / --motion-velocity, which the preset has on already.
#   From the environment. TRAIN=0 stops after the flow, EVAL=0 after training; NOISE and TASK_NOISE are generate-demos'
#   --action-noise and --task-noise; KEYPOINTS and KEYPOINT_CAMERAS train-planner's --keypoint-weight and
#   --keypoint-cameras.)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, $D, $PY
WORK=${1:?usage: benchmarks/planner_recipe.sh WORK [VARIANT]}
VARIANT=${2:-full}
DEMOS=${DEMOS:-100}
TRIALS=${TRIALS:-50}
WORKERS=${WORKERS:-2}
EVAL=${EVAL:-1}
HEAD=${HEAD:-estimate}
RES=benchmarks/results/planner_recipe/$VARIANT
[ "$HEAD" = estimate ] || RES=benchmarks/results/planner_recipe/${HEAD}_$VARIANT
RES=${RESULTS:-$RES}
# generate-demos' default noise is the recipe's: 0.6, and 0.3 on the precise placements (Task.demo_noise)
NOISE=${NOISE:-}
TASK_NOISE=${TASK_NOISE:-}
declare -A seconds
clock() {  # clock NAME command...: run it, keep its wall time (printed to the terminal, unlike lib.sh's timed)
  local name=$1 start
  shift
  start=$(date +%s)
  "$@"
  seconds[$name]=$(($(date +%s) - start))
}

done_ "$WORK/demos" || clock demos $D generate-demos --task all --episodes "$DEMOS" --out "$WORK/demos" \
  ${NOISE:+--action-noise "$NOISE"} ${TASK_NOISE:+--task-noise "$TASK_NOISE"} --workers "$WORKERS" --resume
done_ "$WORK/flow" || clock flow $D extract-flow --in "$WORK/demos" --out "$WORK/flow" --workers "$WORKERS" --resume
[ "${TRAIN:-1}" = 1 ] || exit 0
train=()  # train-planner's options from the environment
[ -n "${STEPS:-}" ] && train+=(--steps "$STEPS")
[ -n "${KEYPOINTS:-}" ] && train+=(--keypoint-weight "$KEYPOINTS")
[ -n "${KEYPOINT_CAMERAS:-}" ] && train+=(--keypoint-cameras "$KEYPOINT_CAMERAS")
[ "${SHIFT_INPUT:-0}" = 1 ] && train+=(--shift-input)
[ "${MOTION_VELOCITY:-0}" = 1 ] && train+=(--motion-velocity)
[ -n "${PERCEPTION_FROM:-}" ] && train+=(--perception-from "$PERCEPTION_FROM")
[ -n "${PERCEPTION_STEPS:-}" ] && train+=(--perception-steps "$PERCEPTION_STEPS")
done_ "$WORK/planner_$VARIANT" || clock planner $D train-planner --data "$WORK/flow" --out "$WORK/planner_$VARIANT" \
  --preset cpu --variant "$VARIANT" --head "$HEAD" "${train[@]}" --cache-dir "$WORK/cache" --resume
record_times() {  # timing.json under RES: the stage times of this run (a resumed run keeps the others)
  mkdir -p "$RES"
  local times
  times=$(for k in "${!seconds[@]}"; do printf '"%s": %s,' "$k" "${seconds[$k]}"; done)
  $PY - "$RES" "{${times%,}}" "$WORK" "$VARIANT" <<'PY'
import json, sys
from pathlib import Path
res, times, work, variant = Path(sys.argv[1]), json.loads(sys.argv[2]), Path(sys.argv[3]), sys.argv[4]
path = res / "timing.json"
old = json.loads(path.read_text())["seconds"] if path.exists() else {}
old.update(times)
manifest = json.loads((work / f"planner_{variant}" / "manifest.json").read_text())
json.dump({"seconds": old, "planner_final": manifest["final"]}, open(path, "w"), indent=1)
print(json.dumps(old))
PY
}
if [ "$EVAL" != 1 ]; then
  record_times
  exit 0
fi

method=$($PY -c "from dsdyn.runtime.closed_loop import planner_alone; print(planner_alone('$VARIANT'))")
clock eval $D eval --method "$method" --planner "$WORK/planner_$VARIANT" --tasks all --episodes "$TRIALS" \
  --delay 0 --workers "$WORKERS" --out "$WORK/eval_$VARIANT" --resume

mkdir -p "$RES"  # before record_times, for the copies
cp "$WORK/eval_$VARIANT/results.json" "$WORK/eval_$VARIANT/report.md" "$WORK/planner_$VARIANT/metrics.jsonl" \
  "$WORK/planner_$VARIANT/curves.png" "$RES/"
record_times
