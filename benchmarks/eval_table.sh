#!/usr/bin/env bash
# The DynBench table: every method of `dsdyn eval --list-methods` on every task at delays
# 0..4 (horizon K = 5, EPISODES trials per task and delay on the same seeds for every method: paired),
# three Res-Refiners over all nine tasks on the full planner (when full is among VARIANTS): train-refiner's
# default (DAgger on the perception's estimates, dsdyn), the paper's RL on pixels (dsdyn-rl,
# REFINER_STEPS) and SFT on the demonstrations (dsdyn-sft), and the default one on the no-future planner
# (the paper's w/o Future), with their learning curves, the motion stream under degraded camera images
# at delay 2 (ROBUST_METHODS x the paper's conditions and target-occlusion=0.5), and the
# summary (benchmarks/dynbench_table.py: paired differences, robustness table and plot, residual
# saturation, the paper's numbers). Every stage resumes, so the script can be rerun after a kill.
#   benchmarks/eval_table.sh [PLANNERS=data/bench_planner]
#   (EPISODES=10 DELAYS=0,1,2,3,4 WORKERS=2 REFINER_STEPS=8000 SFT_STEPS=2000 VARIANTS="full no-future
#    no-flow base direct-flow frame-stack" ROBUST_METHODS="dsdyn dsdyn-no-refiner vlash
#    dsdyn-frame-stack" ROBUST_EPISODES=EPISODES
#    OUT=data/eval_table RES=benchmarks/results/eval_table from the environment; AGAINST="RES1 RES2":
#    other tables' results whose ranking of the methods the summary compares with this one's;
#    REFINER=DIR: a default refiner already trained on PLANNERS/planner_full with the table's recipe,
#    e.g. benchmarks/refiner_recipes.sh's dagger-all-s0, linked as OUT/refiner instead of training one)
# Planners: the cpu preset of benchmarks/planner_recipe.sh, trained in PLANNERS when missing (their stage
# times and final metrics under RES/planners/VARIANT/; its PERCEPTION_STEPS from the environment passes
# through: benchmarks/results/dynbench_table/'s rows are on 3000-step planners, so a run that adds to
# them sets PERCEPTION_STEPS=3000). The variants
# that differ from another only in planning share its perception (--perception-from): no-future plans
# on full's, base on no-flow's (the same motion stream, so the ablation compares planning alone). A
# method whose planner variant is left out of VARIANTS is left out of the table (a cheaper setting).
# Variants go in VARIANTS' order: each one's planner, then (full) the default refiner and its rows, then
# (full) the other refiners, then its methods' sweeps and degraded-image runs, then the report and summary
# of everything so far, before the next planner trains. A run stopped part way so leaves whole rows behind,
# and a rerun goes on from there. The summary keeps every row it has written to RES (RES/methods/): a
# later run into the same RES with other VARIANTS adds its rows to the table (a table made in parts, each
# row naming its commit and planner), and one with the same variant replaces that variant's rows (RES/report,
# dsdyn eval report's, covers the last run's evaluations).
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, refiner_curves, $D, $PY
PLANNERS=${1:-data/bench_planner}  # the recipe's work folder: demos, flow, cache, planner_VARIANT
EPISODES=${EPISODES:-10}
DELAYS=${DELAYS:-0,1,2,3,4}  # the sweep; 0,2,4 ranks the methods as the whole one (docs/results.md, DynBench results)
WORKERS=${WORKERS:-2}
REFINER_STEPS=${REFINER_STEPS:-8000}
SFT_STEPS=${SFT_STEPS:-2000}
VARIANTS=${VARIANTS:-full no-future no-flow base direct-flow frame-stack}
ROBUST_METHODS=${ROBUST_METHODS:-dsdyn dsdyn-no-refiner vlash dsdyn-frame-stack}
ROBUST_EPISODES=${ROBUST_EPISODES:-$EPISODES}
OUT=${OUT:-data/eval_table}
RES=${RES:-benchmarks/results/eval_table}
AGAINST=${AGAINST:-}
mkdir -p "$OUT" "$RES"
TIMES=$OUT/timing.jsonl  # lib.sh's timed: one line per stage run, {"stage", "seconds"} ...
WORK=$OUT                # ... and the stage's log at $WORK/NAME.log

perception_of() {  # the variant whose perception a variant plans on (none: its own)
  case "$1" in
    no-future) echo full;;
    base) echo no-flow;;
  esac
}
declare -A variant_of  # the planner variant each method needs (dsdyn eval --list-methods), read once
while read -r method variant; do variant_of[$method]=$variant; done \
  < <($PY -c "from dsdyn.runtime.methods import METHODS; [print(k, v.variant) for k, v in METHODS.items()]")
for m in $ROBUST_METHODS; do
  [ -n "${variant_of[$m]:-}" ] && continue
  echo "unknown method $m in ROBUST_METHODS; see dsdyn eval --list-methods" >&2
  exit 2
done
evaluate() {  # evaluate METHOD NAME [eval options...]: one eval run at $OUT/NAME
  local method=$1 name=$2 extra=()
  shift 2
  [ "$method" = dsdyn ] && extra=(--refiner "$OUT/refiner")
  [ "$method" = dsdyn-rl ] && extra=(--refiner "$OUT/refiner_rl")
  [ "$method" = dsdyn-sft ] && extra=(--refiner "$OUT/refiner_sft")
  [ "$method" = dsdyn-no-future-rl ] && extra=(--refiner "$OUT/refiner_no-future")
  done_ "$OUT/$name" || timed "eval_${name//\//_}" $D eval --method "$method" \
    --planner "$PLANNERS/planner_${variant_of[$method]}" "${extra[@]}" --tasks all --execute 5 \
    --workers "$WORKERS" --out "$OUT/$name" --resume "$@"
}
summarise() {  # the report and summary of what is evaluated so far (cheap: rerun after each variant)
  local table=("$OUT/expert") m
  for m in "${methods[@]}"; do [ -f "$OUT/$m/manifest.json" ] && table+=("$OUT/$m"); done
  $D eval report "${table[@]}" --out "$RES/report" --overwrite
  # shellcheck disable=SC2086  # AGAINST: a list of folders
  $PY benchmarks/dynbench_table.py "$OUT" "$RES" $AGAINST
}
methods=(pi05 naive dynamicvla rtc vlash dsdyn dsdyn-rl dsdyn-sft dsdyn-no-refiner dsdyn-no-future dsdyn-no-future-rl
         dsdyn-direct-flow dsdyn-frame-stack)
# the paper's conditions, and a grey box over half of the moving target: the occlusion no training
# augmentation draws (docs/planner.md, Degraded images)
CONDITIONS=(occlusion=0.2 occlusion=0.5 occlusion=0.7 low-light high-light noise blink target-occlusion=0.5)
REFINE=(--task all --demos "$PLANNERS/demos" --delay 2 --execute 5 --eval-every 2000 --eval-episodes 2)
# the default refiners (DAgger on the estimates) as benchmarks/refiner_recipes.sh measured the recipe:
# trained at d = 4, K = 4, all nine tasks
DEFAULT_REFINE=(--task all --demos "$PLANNERS/demos" --delay 4 --execute 4 --eval-every 10000 --eval-episodes 1)
REFINER=${REFINER:-}

done_ "$OUT/expert" || timed eval_expert $D eval --method expert --tasks all --episodes $((EPISODES * 5)) \
  --delay 0 --workers "$WORKERS" --out "$OUT/expert" --resume
sweep() {  # sweep VARIANT [METHOD...]: the table's sweep of each METHOD on VARIANT's planner (all of them
  # when none is named) and the degraded-image runs of those among ROBUST_METHODS
  local variant=$1 m c chosen
  shift
  chosen=("$@")
  [ $# -gt 0 ] || chosen=("${methods[@]}")
  for m in "${chosen[@]}"; do
    if [ "${variant_of[$m]}" = "$variant" ]; then
      evaluate "$m" "$m" --episodes "$EPISODES" --delay "$DELAYS"
    fi
  done
  for m in $ROBUST_METHODS; do
    [ "${variant_of[$m]}" = "$variant" ] || continue
    [[ " ${chosen[*]} " == *" $m "* ]] || continue
    for c in "${CONDITIONS[@]}"; do
      evaluate "$m" "robust/$m/$c" --episodes "$ROBUST_EPISODES" --delay 2 --perturb "$c"
    done
  done
}
for variant in $VARIANTS; do
  src=$(perception_of "$variant")
  if [ -n "$src" ] && ! done_ "$PLANNERS/planner_$src"; then
    echo "planner_$variant plans on planner_$src's perception: put $src before $variant in VARIANTS" >&2
    exit 1
  fi
  done_ "$PLANNERS/planner_$variant" || timed "planner_$variant" env EVAL=0 WORKERS="$WORKERS" \
    PERCEPTION_FROM="${src:+$PLANNERS/planner_$src}" RESULTS="$RES/planners/$variant" \
    benchmarks/planner_recipe.sh "$PLANNERS" "$variant"
  if [ "$variant" = full ]; then  # dsdyn's refiners sit on the full planner: a run without it has none
    if [ -n "$REFINER" ] && [ ! -e "$OUT/refiner" ]; then
      done_ "$REFINER" || { echo "REFINER=$REFINER is not a finished train-refiner output" >&2; exit 2; }
      ln -s "$(realpath "$REFINER")" "$OUT/refiner"  # eval checks it sits on this planner
    fi
    done_ "$OUT/refiner" || timed refiner $D train-refiner --planner "$PLANNERS/planner_full" \
      "${DEFAULT_REFINE[@]}" --out "$OUT/refiner" --resume
    refiner_curves "$OUT" "$RES"
    # the default refiner's rows first (dsdyn and its planner alone, clean and degraded), then the paper's
    # two other refiners, so that a run stopped on the way leaves the headline rows whole
    sweep full dsdyn dsdyn-no-refiner
    summarise
    done_ "$OUT/refiner_sft" || timed refiner_sft $D train-refiner --planner "$PLANNERS/planner_full" \
      "${REFINE[@]}" --mode sft --sft-steps "$SFT_STEPS" --eval-every 1000 --out "$OUT/refiner_sft" --resume
    done_ "$OUT/refiner_rl" || timed refiner_rl $D train-refiner --planner "$PLANNERS/planner_full" \
      "${REFINE[@]}" --mode rl --inputs images --env-steps "$REFINER_STEPS" --out "$OUT/refiner_rl" --resume
    refiner_curves "$OUT" "$RES"
  fi
  if [ "$variant" = no-future ]; then  # the paper's w/o Future: the default refiner on this planner
    done_ "$OUT/refiner_no-future" || timed refiner_no-future $D train-refiner \
      --planner "$PLANNERS/planner_no-future" --method dsdyn-no-future "${DEFAULT_REFINE[@]}" \
      --out "$OUT/refiner_no-future" --resume
    refiner_curves "$OUT" "$RES"
  fi
  sweep "$variant"
  summarise
done
