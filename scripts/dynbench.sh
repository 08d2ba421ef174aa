#!/usr/bin/env bash
# The whole DynBench benchmark from nothing, cpu preset: demos, flow, every planner variant, the
# Res-Refiner (RL and SFT) on the full planner, eval of every method over the delay sweep, one
# combined report.
#
#   scripts/dynbench.sh [WORK_DIR]          (defaults: data/dynbench, artifacts/dynbench)
#   EPISODES=50 DEMOS=100 STEPS=<preset> REFINER_STEPS=4000 WORKERS=2 DELAYS=0,1,2,3,4 EXECUTE=5 scripts/dynbench.sh
#
# Stages resume where a killed run stopped (--resume). On a 2-core CPU machine, measured pieces:
# demos (270 episodes) 1 min, flow 1 min, each planner variant about 9 min (6 variants), and eval
# about 1.5 s per episode per worker, so the default 12 methods x 9 tasks x 5 delays x 50 trials take
# several hours; lower EPISODES or TASKS for a first look. The refiner's RL run takes about 15 min per
# 4000 environment steps on one task (one refiner is trained over all TASKS).
set -euo pipefail
cd "$(dirname "$0")/.."
make setup >/dev/null
DSDYN=.venv/bin/dsdyn
DATA=${1:-data/dynbench}
ART=${ART:-artifacts/dynbench}
EPISODES=${EPISODES:-50}
DEMOS=${DEMOS:-100}
STEPS=${STEPS:-}
WORKERS=${WORKERS:-2}
DELAYS=${DELAYS:-0,1,2,3,4}
EXECUTE=${EXECUTE:-5}
TASKS=${TASKS:-all}
REFINER_STEPS=${REFINER_STEPS:-4000}
REFINER_DELAY=${REFINER_DELAY:-2}

# Demos, flow and every planner variant: the planner recipe (benchmarks/planner_recipe.sh), so the
# benchmark's planners are the ones whose closed-loop success is measured there.
for variant in full no-flow no-future direct-flow frame-stack base; do
  EVAL=0 DEMOS="$DEMOS" WORKERS="$WORKERS" STEPS="$STEPS" benchmarks/planner_recipe.sh "$DATA" "$variant"
done
for mode in rl sft; do
  $DSDYN train-refiner --planner "$DATA/planner_full" --task "$TASKS" --demos "$DATA/demos" --mode "$mode" \
    --env-steps "$REFINER_STEPS" --delay "$REFINER_DELAY" --execute "$EXECUTE" --out "$ART/refiner/$mode" --resume
done

planner_for() {  # the planner variant each method needs (dsdyn eval --list-methods)
  case "$1" in
    expert) echo "";;
    pi05|naive|dynamicvla|rtc) echo base;;
    vlash|dsdyn-no-flow) echo no-flow;;
    dsdyn|dsdyn-no-refiner|refiner-sft) echo full;;
    dsdyn-no-future) echo no-future;;
    dsdyn-direct-flow) echo direct-flow;;
    dsdyn-frame-stack) echo frame-stack;;
  esac
}
runs=()
for method in expert pi05 naive dynamicvla rtc vlash dsdyn refiner-sft dsdyn-no-flow dsdyn-no-future \
              dsdyn-no-refiner dsdyn-direct-flow dsdyn-frame-stack; do
  variant=$(planner_for "$method")
  planner_args=()
  [ -n "$variant" ] && planner_args=(--planner "$DATA/planner_$variant")
  [ "$method" = dsdyn ] && planner_args+=(--refiner "$ART/refiner/rl")
  [ "$method" = refiner-sft ] && planner_args+=(--refiner "$ART/refiner/sft")
  $DSDYN eval --method "$method" "${planner_args[@]}" --tasks "$TASKS" --episodes "$EPISODES" \
    --delay "$DELAYS" --execute "$EXECUTE" --workers "$WORKERS" --out "$ART/eval/$method" --resume
  runs+=("$ART/eval/$method")
done
$DSDYN eval report "${runs[@]}" --out "$ART/report"
echo "combined report: $ART/report/report.md"
