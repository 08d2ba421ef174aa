#!/usr/bin/env bash
# Does stepping train-refiner's episodes side by side (--lockstep) change what the default refiner
# learns? The DynBench table's default refiner (DAgger on the perception's estimates, all nine tasks,
# d = 4, K = 4) trained on one planner with --lockstep 1 (one episode at a time, as before the option)
# and --lockstep 10, on several training seeds, then `dsdyn eval --method dsdyn` of each on the table's
# seeds (EPISODES a task and delay), paired episode by episode within each training seed.
#   experiments/refiner_lockstep.sh WORK [PLANNER=WORK/planner_full]
#   (RUNS="10:0 1:0 10:1 1:1 10:2 1:2" as LOCKSTEP:SEED in the order run, EPISODES=10 DELAYS=0,2,4
#    WORKERS=2 from the environment)
# WORK is a benchmarks/planner_recipe.sh folder (WORK/demos). Runs land in WORK/lockstep_study, each
# skipped once finished (so a killed run resumes and RUNS can grow); writes
# experiments/results/refiner_lockstep.json over the runs finished so far.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/refiner_lockstep.sh WORK [PLANNER]}
PLANNER=${2:-$WORK/planner_full}
RUNS=${RUNS:-10:0 1:0 10:1 1:1 10:2 1:2}
EPISODES=${EPISODES:-10}
DELAYS=${DELAYS:-0,2,4}
WORKERS=${WORKERS:-2}
D=".venv/bin/dsdyn"
OUT="$WORK/lockstep_study"
mkdir -p "$OUT"
REFINE=(--planner "$PLANNER" --task all --demos "$WORK/demos" --delay 4 --execute 4 --eval-every 10000
  --eval-episodes 1)  # benchmarks/eval_table.sh's DEFAULT_REFINE
for run in $RUNS; do
  lockstep=${run%%:*} seed=${run##*:}
  name="l${lockstep}_s${seed}"
  if [ ! -f "$OUT/refiner_$name/manifest.json" ]; then
    start=$SECONDS
    $D train-refiner "${REFINE[@]}" --lockstep "$lockstep" --seed "$seed" --out "$OUT/refiner_$name" \
      --resume > "$OUT/refiner_$name.log" 2>&1
    echo $((SECONDS - start)) > "$OUT/refiner_$name.seconds"  # the whole command, start-up included
  fi
  [ -f "$OUT/eval_$name/results.json" ] ||
    $D eval --method dsdyn --planner "$PLANNER" --refiner "$OUT/refiner_$name" --tasks all \
      --episodes "$EPISODES" --delay "$DELAYS" --execute 5 --workers "$WORKERS" --out "$OUT/eval_$name" \
      --overwrite > "$OUT/eval_$name.log" 2>&1
  .venv/bin/python experiments/refiner_lockstep_summary.py "$OUT" \
    "RUNS=\"$RUNS\" EPISODES=$EPISODES DELAYS=$DELAYS experiments/refiner_lockstep.sh $WORK $PLANNER"
done
