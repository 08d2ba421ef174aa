#!/usr/bin/env bash
# How wrong is the perception when part of the moving target is hidden? The headline planner alone at
# delay 0 (experiments/closed_loop_perception.py, 4 episodes a task) on clean images and under
# target-occlusion=0.5, its estimate of the moving target scored against the simulator on its own
# closed-loop states. Writes experiments/results/occluded_perception/NAME_CONDITION.json.
#   experiments/occluded_perception.sh WORK [NAME:PLANNER ...]   (default base:WORK/planner_full)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/occluded_perception.sh WORK [NAME:PLANNER ...]}
shift
PLANNERS=("$@")
[ ${#PLANNERS[@]} -gt 0 ] || PLANNERS=("base:$WORK/planner_full")
R=experiments/results/occluded_perception
mkdir -p "$R"
for p in "${PLANNERS[@]}"; do
  name=${p%%:*} planner=${p#*:}
  for c in clean target-occlusion=0.5; do
    extra=()
    [ "$c" = clean ] || extra=(--perturb "$c")
    [ -f "$R/${name}_$c.json" ] || .venv/bin/python experiments/closed_loop_perception.py "$planner" \
      --episodes 4 "${extra[@]}" --out "$R/${name}_$c.json" > "$R/${name}_$c.log" 2>&1
  done
done
