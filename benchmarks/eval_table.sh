#!/usr/bin/env bash
# The DynBench table: every method of `dsdyn eval --list-methods` on every task at delays
# 0..4 (horizon K = 5, EPISODES trials per task and delay on the same seeds for every method: paired),
# three Res-Refiners over all nine tasks on the full planner (when full is among VARIANTS): train-refiner's
# default (DAgger on the perception's estimates, dsdyn), the paper's RL on pixels (dsdyn-rl,
# REFINER_STEPS) and SFT on the demonstrations (dsdyn-sft), and the default one on the no-future planner
# (the paper's w/o Future) and on the no-flow one (its w/o Flow), with their learning curves, the motion stream under degraded camera images
# at delay 2 (ROBUST_METHODS x the paper's conditions and target-occlusion=0.5), and the
# summary (benchmarks/dynbench_table.py: paired differences, robustness table and plot, residual
# saturation, the paper's numbers). Every stage resumes, so the script can be rerun after a kill.
#   benchmarks/eval_table.sh [PLANNERS=data/bench_planner]
#   (SPLIT=test: eval's --split, the seeds every evaluation runs on (dev where a recipe is being chosen);
#    EPISODES=10 DELAYS=0,1,2,3,4 SLOTS=2 WORKERS=1 REFINER_STEPS=8000 SFT_STEPS=2000 VARIANTS="full no-future
#    no-flow base direct-flow frame-stack" REFINERS="dagger rl sft no-future no-flow": the refiner runs to
#    train (dagger, rl, sft on the full planner, the default one on the no-future and no-flow planners), a
#    method whose refiner is left out is left out of the table; ROBUST_METHODS="dsdyn dsdyn-no-refiner vlash
#    dsdyn-frame-stack" ROBUST_EPISODES=EPISODES ROBUST_ARGS=--auto-exposure: eval options of the
#    degraded-image runs, ROBUST_ARGS= for none: the perception alone, as the table from nothing measured it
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
# The stages run SLOTS at once, each on one thread and WORKERS eval processes (SLOTS=1: one at a time,
# every thread), each as soon as the folders it reads are finished, longest first: the demonstrations and
# flow, then the planners, then the refiners, then the sweeps (dsdyn's and its planner alone's first) and
# the degraded-image runs, then the report and summary. A run stopped part way leaves whole stages behind,
# and a rerun goes on from there. The summary keeps every row it has written to RES (RES/methods/): a
# later run into the same RES with other VARIANTS adds its rows to the table (a table made in parts, each
# row naming its commit and planner), and one with the same variant replaces that variant's rows (RES/report,
# dsdyn eval report's, covers the last run's evaluations).
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, refiner_curves, $D, $PY
PLANNERS=${1:-data/bench_planner}  # the recipe's work folder: demos, flow, cache, planner_VARIANT
SPLIT=${SPLIT:-test}
EPISODES=${EPISODES:-10}
DELAYS=${DELAYS:-0,1,2,3,4}  # the sweep; 0,2,4 ranks the methods as the whole one (docs/experiments.md, DynBench results)
SLOTS=${SLOTS:-2}  # stages at once; each on one thread when several (two one-thread stages side by side
# each run about as fast as one alone, where a second thread buys a planner 1.2x: docs/experiments.md)
WORKERS=${WORKERS:-$((SLOTS > 1 ? 1 : 2))}  # each stage's eval worker processes
[ "$SLOTS" = 1 ] || export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
REFINER_STEPS=${REFINER_STEPS:-8000}
SFT_STEPS=${SFT_STEPS:-2000}
VARIANTS=${VARIANTS:-full no-future no-flow base direct-flow frame-stack}
REFINERS=${REFINERS:-dagger rl sft no-future no-flow}
for r in $REFINERS; do
  [[ " dagger rl sft no-future no-flow " == *" $r "* ]] && continue
  echo "unknown refiner run $r in REFINERS; valid: dagger rl sft no-future no-flow" >&2
  exit 2
done
ROBUST_METHODS=${ROBUST_METHODS:-dsdyn dsdyn-no-refiner vlash dsdyn-frame-stack}
ROBUST_EPISODES=${ROBUST_EPISODES:-$EPISODES}
read -r -a ROBUST_ARGS <<< "${ROBUST_ARGS---auto-exposure}"  # restores the light (docs/runtime.md)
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
evaluate() {  # evaluate METHOD NAME [eval options...]: queue one eval run at $OUT/NAME
  local method=$1 name=$2 refiner needs=("$PLANNERS/planner_${variant_of[$1]}") extra=()
  shift 2
  case $method in
    dsdyn) refiner=refiner;;
    dsdyn-rl) refiner=refiner_rl;;
    dsdyn-sft) refiner=refiner_sft;;
    dsdyn-no-future-rl) refiner=refiner_no-future;;
    dsdyn-no-flow-refined) refiner=refiner_no-flow;;
    *) refiner=;;
  esac
  [ -z "$refiner" ] || { extra=(--refiner "$OUT/$refiner"); needs+=("$OUT/$refiner"); }
  queue "$OUT/$name" "${needs[@]}" -- timed "eval_${name//\//_}" $D eval --method "$method" \
    --planner "$PLANNERS/planner_${variant_of[$method]}" "${extra[@]}" --tasks all --execute 5 \
    --workers "$WORKERS" --split "$SPLIT" --out "$OUT/$name" --resume "$@"
}
refiner_of() {  # the REFINERS entry a method's refiner is (none: it runs without one)
  case "$1" in
    dsdyn) echo dagger;;
    dsdyn-rl) echo rl;;
    dsdyn-sft) echo sft;;
    dsdyn-no-future-rl) echo no-future;;
    dsdyn-no-flow-refined) echo no-flow;;
  esac
}
wanted() {  # wanted METHOD: its planner variant is in VARIANTS and its refiner (if any) in REFINERS
  local r
  [[ " $VARIANTS " == *" ${variant_of[$1]} "* ]] || return 1
  r=$(refiner_of "$1")
  [ -z "$r" ] || [[ " $REFINERS " == *" $r "* ]]
}
summarise() {  # the report and summary of what is evaluated so far (cheap: rerun after each variant)
  local table=("$OUT/expert") m
  for m in "${methods[@]}"; do [ -f "$OUT/$m/manifest.json" ] && table+=("$OUT/$m"); done
  $D eval report "${table[@]}" --out "$RES/report" --overwrite
  # shellcheck disable=SC2086  # AGAINST: a list of folders
  $PY benchmarks/dynbench_table.py "$OUT" "$RES" $AGAINST
}
methods=(pi05 naive dynamicvla rtc vlash dsdyn dsdyn-rl dsdyn-sft dsdyn-no-refiner dsdyn-no-future dsdyn-no-future-rl
         dsdyn-no-flow-refined dsdyn-direct-flow dsdyn-frame-stack)
# the paper's conditions, and a grey box over half of the moving target: the occlusion no training
# augmentation draws (docs/planner.md, Degraded images)
CONDITIONS=(occlusion=0.2 occlusion=0.5 occlusion=0.7 low-light high-light noise blink target-occlusion=0.5)
REFINE=(--task all --demos "$PLANNERS/demos" --delay 2 --execute 5 --eval-every 2000 --eval-episodes 2)
# the default refiners (DAgger on the estimates) as benchmarks/refiner_recipes.sh measured the recipe:
# trained at d = 4, K = 4, all nine tasks
DEFAULT_REFINE=(--task all --demos "$PLANNERS/demos" --delay 4 --execute 4 --eval-every 10000 --eval-episodes 1)
REFINER=${REFINER:-}

# Stages run SLOTS at once (queue and run_queue, lib.sh), each as soon as what it reads is finished:
# the planners and refiners first (the longest), then the sweeps, the headline rows first, then the
# degraded-image runs. The demonstrations and flow, which every planner and refiner reads, come first, on
# every slot's workers.
if [ -n "$REFINER" ] && [ ! -e "$OUT/refiner" ] && [[ " $VARIANTS " == *" full "* ]]; then
  done_ "$REFINER" || { echo "REFINER=$REFINER is not a finished train-refiner output" >&2; exit 2; }
  ln -s "$(realpath "$REFINER")" "$OUT/refiner"  # eval checks it sits on this planner
fi
done_ "$PLANNERS/flow" || timed demos_flow env TRAIN=0 WORKERS=$((SLOTS * WORKERS)) \
  benchmarks/planner_recipe.sh "$PLANNERS"
for variant in $VARIANTS; do  # the planners with their own perception, then those planning on another's
  [ -z "$(perception_of "$variant")" ] || continue
  queue "$PLANNERS/planner_$variant" -- timed "planner_$variant" env EVAL=0 WORKERS="$WORKERS" \
    RESULTS="$RES/planners/$variant" benchmarks/planner_recipe.sh "$PLANNERS" "$variant"
done
for variant in $VARIANTS; do
  src=$(perception_of "$variant")
  [ -n "$src" ] || continue
  if ! done_ "$PLANNERS/planner_$src" && [[ " $VARIANTS " != *" $src "* ]]; then
    echo "planner_$variant plans on planner_$src's perception: add $src to VARIANTS" >&2
    exit 1
  fi
  queue "$PLANNERS/planner_$variant" "$PLANNERS/planner_$src" -- timed "planner_$variant" env EVAL=0 \
    WORKERS="$WORKERS" PERCEPTION_FROM="$PLANNERS/planner_$src" RESULTS="$RES/planners/$variant" \
    benchmarks/planner_recipe.sh "$PLANNERS" "$variant"
done
full=$PLANNERS/planner_full
# each refiner run where the method that runs it is wanted (its planner in VARIANTS, its entry in REFINERS)
! wanted dsdyn || queue "$OUT/refiner" "$full" -- timed refiner $D train-refiner --planner "$full" \
  "${DEFAULT_REFINE[@]}" --out "$OUT/refiner" --resume
! wanted dsdyn-rl || queue "$OUT/refiner_rl" "$full" -- timed refiner_rl $D train-refiner --planner "$full" \
  "${REFINE[@]}" --mode rl --inputs images --env-steps "$REFINER_STEPS" --out "$OUT/refiner_rl" --resume
for ablation in no-future no-flow; do  # the paper's w/o Future and w/o Flow: the default refiner on that planner
  method=$([ $ablation = no-future ] && echo dsdyn-no-future-rl || echo dsdyn-no-flow-refined)
  alone=$([ $ablation = no-future ] && echo dsdyn-no-future || echo vlash)  # the planner alone's method
  ! wanted "$method" || queue "$OUT/refiner_$ablation" "$PLANNERS/planner_$ablation" -- timed "refiner_$ablation" \
    $D train-refiner --planner "$PLANNERS/planner_$ablation" --method "$alone" "${DEFAULT_REFINE[@]}" \
    --out "$OUT/refiner_$ablation" --resume
done
! wanted dsdyn-sft || queue "$OUT/refiner_sft" "$full" -- timed refiner_sft $D train-refiner --planner "$full" \
  "${REFINE[@]}" --mode sft --sft-steps "$SFT_STEPS" --eval-every 1000 --out "$OUT/refiner_sft" --resume
queue "$OUT/expert" -- timed eval_expert $D eval --method expert --tasks all --episodes $((EPISODES * 5)) \
  --delay 0 --workers "$WORKERS" --split "$SPLIT" --out "$OUT/expert" --resume
sweeps=(dsdyn dsdyn-no-refiner)  # the headline rows first, so that a run stopped on the way has them whole
for m in "${methods[@]}"; do [[ " ${sweeps[*]} " == *" $m "* ]] || sweeps+=("$m"); done
for m in "${sweeps[@]}"; do
  wanted "$m" || continue  # a method whose planner or refiner is left out
  evaluate "$m" "$m" --episodes "$EPISODES" --delay "$DELAYS"
done
for m in $ROBUST_METHODS; do
  wanted "$m" || continue
  for c in "${CONDITIONS[@]}"; do
    evaluate "$m" "robust/$m/$c" --episodes "$ROBUST_EPISODES" --delay 2 --perturb "$c" ${ROBUST_ARGS[@]+"${ROBUST_ARGS[@]}"}
  done
done
run_queue "$SLOTS"
refiner_curves "$OUT" "$RES"
summarise
