#!/usr/bin/env bash
# Refiner recipes on state, ranked on several training seeds (resumable).
#
# The latency study's setting: demonstrations without cameras, the time-shift planner on state
# (WORK/demos, WORK/planner_full: trained here when missing, as benchmarks/latency_study.sh trains
# them), refiners trained at d = DELAY = 4, K = 4 over all nine tasks (TASKS). With INPUTS=estimate
# (or images) the refiners sit on the image planner of benchmarks/planner_recipe.sh WORK (WORK/demos,
# WORK/planner_full, the estimate head) and read its perception's estimate of the objects (or pixels). For each recipe of RECIPES and each
# training seed of SEEDS: train-refiner -> WORK/refiner_RECIPE-sSEED, then dsdyn eval at d = 4 on the
# choosing seeds (eval --seed CHOOSE, TRIALS a task), beside the planner alone on the same seeds.
# With FINAL=RECIPE, that recipe's refiners (and the planner alone) are evaluated at d = 0..4,
# K = max(d, 1), on the reporting seeds (eval --seed REPORT: never used for choosing).
# benchmarks/refiner_recipes.py then pairs every run with the planner alone (per seed, and the mean
# over seeds) and writes benchmarks/results/refiner_recipes/ (summary.json, summary.md), and every
# refiner's training curve (curves.png, refiner_runs.json; RL from scratch is judged by its curve alone).
#   benchmarks/refiner_recipes.sh [WORK=data/refiner_recipes]
#   (RECIPES="default" SEEDS="0 1 2" TRIALS=30 FINAL= CHOOSE=0 REPORT=500000 WORKERS=2 DEMOS=200
#    EVAL_EVERY=2500 EVAL_EPISODES=3 (the training curve's points) EVAL_TASKS=all (a refiner's evals; the
#    planner alone's stay on TASKS, paired on those the refiner ran) RESULTS=benchmarks/results/refiner_recipes
#    INPUTS=state TASKS=all DELAY=4 (training at d = K = DELAY, choosing at it)
#    from the environment)
# A recipe is a name in recipe() below: the train-refiner options it adds to the defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/refiner_recipes}
RECIPES=${RECIPES:-default}
SEEDS=${SEEDS:-0 1 2}
TRIALS=${TRIALS:-30}
CHOOSE=${CHOOSE:-0}
REPORT=${REPORT:-500000}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-benchmarks/results/refiner_recipes}
INPUTS=${INPUTS:-state}
TASKS=${TASKS:-all}
DELAY=${DELAY:-4}
mkdir -p "$WORK/eval"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh  # done_, timed, $D, $PY
export OMP_NUM_THREADS=1  # two single-threaded jobs at a time use the two cores best

recipe() {  # the options each recipe adds to train-refiner's defaults (the cpu preset: DAgger, 200
  # demonstrations a task, 40000 environment steps, two supervised steps each; --inputs INPUTS)
  case $1 in
    default) echo "" ;;
    # RLPD as the paper runs it: SAC, one-step TD, 5000 environment steps
    sac) echo "--mode rl --algorithm sac --n-step 1 --residual-penalty 0 --actor-starts 0 --discount 0.97 --env-steps 5000" ;;
    # a deterministic actor (TD3) held near the planner, 3-step returns, the critic warmed up first
    td3) echo "--mode rl --algorithm td3 --n-step 3 --residual-penalty 1 --actor-starts 2000 --discount 0.99 --env-steps 20000" ;;
    # td3 on five times the episodes at the same number of updates (an update every 5 steps)
    td3-long) echo "--mode rl --algorithm td3 --n-step 3 --residual-penalty 1 --actor-starts 2000 --discount 0.99 --env-steps 100000 --update-every 5 --eval-every 20000" ;;
    # td3-long exploring with noise held for 10 steps (a third of a second) at 0.5 of the bound
    td3-held) echo "--mode rl --algorithm td3 --n-step 3 --residual-penalty 1 --actor-starts 2000 --discount 0.99 --env-steps 100000 --update-every 5 --eval-every 20000 --exploration-hold 10 --exploration-noise 0.5" ;;
    # td3-held with filtered BC: a successful episode's steps anchor the actor to the u they took
    td3-filtered) echo "$(recipe td3-held) --success-labels --no-demo-labels --bc-weight 4 --env-steps 60000" ;;
    # td3 deciding every 5 control steps (each residual held for a sixth of a second; a row per decision),
    # exploring at 0.5 of the bound per decision, 30000 environment steps
    td3-act5) echo "--mode rl --algorithm td3 --n-step 3 --residual-penalty 1 --actor-starts 2000 --discount 0.99 --act-every 5 --exploration-noise 0.5 --env-steps 30000 --eval-every 10000" ;;
    # RL from scratch (no planner: the network's output is the whole action), td3's algorithm, five
    # times td3's environment steps at its number of updates; judged by its learning curve only
    scratch) echo "--mode scratch --algorithm td3 --n-step 3 --actor-starts 2000 --discount 0.99 --env-steps 100000 --update-every 5 --eval-every 10000" ;;
    # td3 on moving_insert alone (a per-task refiner on a placement task; evaluate with EVAL_TASKS=moving_insert)
    td3-insert) echo "$(recipe td3) --task moving_insert" ;;
    # td3 with potential-based reward shaping by task progress (the stage reached and closeness to its
    # goal, from the task's diagnostics) beside the success reward, at weight W
    td3-shaped) echo "$(recipe td3) --shaping 1" ;;
    # td3-shaped with the stages alone in the potential: a bonus per stage reached, no pull towards the goal
    td3-stages) echo "$(recipe td3-shaped) --shaping-terms stages" ;;
    # td3 with DAgger's labels: the scripted expert labels every online step with the residual it asks
    # for at the state the refiner reached, and the actor's anchor pulls towards them (and towards the
    # demonstrations' labels) at four times the pull towards zero
    td3-dagger) echo "$(recipe td3) --expert-labels --bc-weight 4" ;;
    # DAgger: the refiner drives its own online episodes (no exploration noise), the scripted expert
    # labels each step with the residual it asks for there, and the refiner is fitted to these labels
    # and the demonstrations' (a supervised step per environment step; no critic, no reward)
    # (measured as --mode sft --expert-labels before DAgger was a mode of its own: the same training)
    dagger) echo "--mode dagger --max-demos 30 --env-steps 20000 --utd-ratio 1" ;;
    # dagger with all 200 demonstrations a task for the offline half (not 30), nothing else changed
    dagger-demos) echo "$(recipe dagger) --max-demos 200" ;;
    # dagger on more data: all 200 demonstrations a task for the offline half (not 30), twice the
    # environment steps, two supervised steps per environment step: train-refiner's defaults
    dagger-all) echo "--mode dagger" ;;
    # dagger-all on a quarter of the environment steps (a smaller task set: the quickstart's two tasks)
    dagger-short) echo "--mode dagger --env-steps 10000" ;;
    # SFT on the demonstrations' residual labels alone (the paper's SFT baseline: 30 a task, 2000 steps)
    sft) echo "--mode sft" ;;
    # td3 without the pull towards the planner's action
    td3-nopenalty) echo "--mode rl --algorithm td3 --n-step 3 --residual-penalty 0 --actor-starts 2000 --discount 0.99 --env-steps 20000" ;;
    *) echo "refiner_recipes.sh: unknown recipe $1 (see recipe() in the script)" >&2; return 1 ;;
  esac
}
for r in $RECIPES ${FINAL:-}; do recipe "$r" > /dev/null; done  # a wrong name fails before any stage

if [ "$INPUTS" = state ]; then
  done_ "$WORK/demos" || timed demos $D generate-demos --task all --episodes "${DEMOS:-200}" --cameras none \
    --action-noise 0.3 --out "$WORK/demos" --workers "$WORKERS" --resume
  done_ "$WORK/planner_full" || timed planner_full $D train-planner --inputs state --variant full \
    --data "$WORK/demos" --out "$WORK/planner_full" --resume
else  # refiners on images read an image planner of benchmarks/planner_recipe.sh (the estimate head)
  for need in demos planner_full; do
    done_ "$WORK/$need" && continue
    echo "refiner_recipes.sh: INPUTS=$INPUTS needs $WORK/$need: make it with benchmarks/planner_recipe.sh $WORK" >&2
    exit 2
  done
fi

train() {  # train NAME SEED
  local out=$WORK/refiner_$1-s$2
  # shellcheck disable=SC2046
  done_ "$out" || timed "refiner_$1-s$2" $D train-refiner --inputs "$INPUTS" --planner "$WORK/planner_full" \
    --task "$TASKS" --demos "$WORK/demos" --out "$out" --delay "$DELAY" --execute $((DELAY > 1 ? DELAY : 1)) --seed "$2" \
    --eval-every "${EVAL_EVERY:-2500}" --eval-episodes "${EVAL_EPISODES:-3}" --resume $(recipe "$1")
}
refiner_method() {  # the eval method of a refiner: the first that runs its mode (dsdyn for DAgger, ...)
  $PY -c 'import json, sys; from dsdyn.runtime.methods import METHODS; from dsdyn.stages.evaluate import trained_mode
mode = trained_mode(sys.argv[1], json.load(open(sys.argv[1] + "/model/config.json"))["mode"])
print(next(n for n, m in METHODS.items() if mode in m.refiners))' "$1"
}
evaluate() {  # evaluate NAME SEEDBASE DELAYS [REFINER]: the planner alone without a refiner
  local out=$WORK/eval/$1 method=dsdyn-no-refiner refiner=() tasks=$TASKS
  [ -n "${4:-}" ] && { method=$(refiner_method "$4"); refiner=(--refiner "$4"); tasks=${EVAL_TASKS:-$TASKS}; }
  [ -f "$out/results.json" ] || timed "eval_$1" $D eval --method "$method" --planner "$WORK/planner_full" \
    "${refiner[@]}" --tasks "$tasks" --episodes "$TRIALS" --delay "$3" --execute 0 --seed "$2" \
    --workers "$WORKERS" --out "$out" --resume
}

evaluate planner_choose "$CHOOSE" "$DELAY"
for r in $RECIPES; do
  set -- $SEEDS
  while [ $# -gt 0 ]; do  # two training runs at a time, one core each
    train "$r" "$1" &
    [ $# -gt 1 ] && train "$r" "$2" &
    wait
    shift $(($# > 1 ? 2 : 1))
  done
  [ "$r" = scratch ] && continue  # no planner to pair with: its curve is the comparison
  for s in $SEEDS; do evaluate "$r-s$s.choose" "$CHOOSE" "$DELAY" "$WORK/refiner_$r-s$s"; done
done
if [ -n "${FINAL:-}" ]; then
  evaluate planner_report "$REPORT" 0,1,2,3,4
  for s in $SEEDS; do
    train "$FINAL" "$s"
    evaluate "$FINAL-s$s.report" "$REPORT" 0,1,2,3,4 "$WORK/refiner_$FINAL-s$s"
  done
fi
$PY benchmarks/refiner_recipes.py "$WORK" --results "$RESULTS"
refiner_curves "$WORK" "$RESULTS"  # every finished refiner's training curve: curves.png, refiner_runs.json
