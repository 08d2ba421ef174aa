#!/usr/bin/env bash
# DAgger for the Flow-Planner, resumable: the expert labels the states the planner itself visits, and
# the planner retrains on them beside the demonstrations.
#   experiments/dagger.sh WORK state   the state track: WORK/demos (no cameras) -> WORK/planner_0 (base
#                                     variant, eval's pi05) -> rounds
#   experiments/dagger.sh WORK image   the image track: WORK holds benchmarks/planner_recipe.sh's demos,
#                                     flow and planner_full (its planner_0) -> rounds
# Round r: generate-demos --policy planner_{r-1} (BETA: the chance the expert acts on a step; seeds
# 5000 r ...) -> [image: extract-flow] -> planner_r on the demonstrations and every DAgger set so far
# (state: from scratch; image: --init planner_{r-1} with PERCEPTION more perception steps, which also
# retrains the planner on the new estimates) -> the planner alone in closed loop at delay 0, TRIALS per
# task. Each round's results.json and report.md go to experiments/results/dagger/TRACK/round_R/, and
# summary.json there holds every round's success and stage times. A control follows (CONTROL=1, the
# default): the planner on as many more expert demonstrations instead, trained the same way
# (round_control/).
# With LONGER=N (image track), the last round's planner then continues (--init) with N more perception
# steps on the same data (round_longer/): is the perception on the planner's own states undertrained?
# With PLANNING_ONLY=1 (image track), each round's planner plans on planner_0's frozen perception
# (--perception-from) instead of continuing it: the planner learns to act on its own estimates of its own
# states, at about a quarter of the cost.
#   (ROUNDS=1 BETA=0.5 DEMOS=100 TRIALS=50 WORKERS=2 PERCEPTION=1500 LONGER=0 PLANNING_ONLY=0 CONTROL=1
#   RESULTS=experiments/results/dagger/TRACK from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/dagger.sh WORK state|image}
TRACK=${2:?usage: experiments/dagger.sh WORK state|image}
ROUNDS=${ROUNDS:-1}
BETA=${BETA:-0.5}
DEMOS=${DEMOS:-100}
TRIALS=${TRIALS:-50}
WORKERS=${WORKERS:-2}
PERCEPTION=${PERCEPTION:-1500}
RES=${RESULTS:-experiments/results/dagger/$TRACK}
mkdir -p "$WORK" "$RES"
TIMES=$WORK/timing_$TRACK.jsonl
source benchmarks/lib.sh

case $TRACK in
  state)
    cameras=(--cameras none)
    method=pi05
    execute=0  # K = 1 at delay 0, as in the latency study
    data=(--data "$WORK/demos")
    done_ "$WORK/demos" || timed demos $D generate-demos --task all --episodes "$DEMOS" --cameras none \
      --action-noise 0.3 --out "$WORK/demos" --workers "$WORKERS" --resume
    done_ "$WORK/planner_0" || timed planner_0 $D train-planner --inputs state --variant base \
      --data "$WORK/demos" --out "$WORK/planner_0" --resume
    ;;
  image)
    cameras=()
    method=dsdyn-no-refiner
    execute=5  # eval's default
    data=(--data "$WORK/flow")
    done_ "$WORK/planner_full" || { echo "run benchmarks/planner_recipe.sh $WORK full first" >&2; exit 1; }
    [ -e "$WORK/planner_0" ] || ln -s planner_full "$WORK/planner_0"
    ;;
  *) echo "TRACK is state or image, not $TRACK" >&2; exit 1 ;;
esac

evaluate() {  # evaluate ROUND: the planner alone at delay 0, copied to RES/round_ROUND
  local r=$1
  done_ "$WORK/eval_$TRACK$r" || timed "eval_$r" $D eval --method "$method" --planner "$WORK/planner_$r" \
    --tasks all --episodes "$TRIALS" --delay 0 --execute "$execute" --workers "$WORKERS" \
    --out "$WORK/eval_$TRACK$r" --resume
  mkdir -p "$RES/round_$r"
  cp "$WORK/eval_$TRACK$r/results.json" "$WORK/eval_$TRACK$r/report.md" "$RES/round_$r/"
}

evaluate 0
for r in $(seq 1 "$ROUNDS"); do
  prev=$((r - 1))
  done_ "$WORK/dagger_$r" || timed "dagger_$r" $D generate-demos --task all --episodes "$DEMOS" \
    --seed $((5000 * r)) "${cameras[@]}" --policy "$WORK/planner_$prev" --execute "$execute" --beta "$BETA" \
    --action-noise 0.3 --out "$WORK/dagger_$r" --workers "$WORKERS" --resume
  if [ "$TRACK" = state ]; then
    data+=(--data "$WORK/dagger_$r")
    done_ "$WORK/planner_$r" || timed "planner_$r" $D train-planner --inputs state --variant base \
      "${data[@]}" --out "$WORK/planner_$r" --resume
  else
    done_ "$WORK/flow_dagger_$r" || timed "flow_$r" $D extract-flow --in "$WORK/dagger_$r" \
      --out "$WORK/flow_dagger_$r" --workers "$WORKERS" --resume
    data+=(--data "$WORK/flow_dagger_$r")
    start=(--init "$WORK/planner_$prev" --perception-steps "$PERCEPTION")
    [ "${PLANNING_ONLY:-0}" = 1 ] && start=(--perception-from "$WORK/planner_0")
    done_ "$WORK/planner_$r" || timed "planner_$r" $D train-planner "${data[@]}" \
      --out "$WORK/planner_$r" --preset cpu --head estimate "${start[@]}" \
      --cache-dir "$WORK/cache" --rollout-every 0 --resume
    # (--rollout-every 0: closed-loop checks while training only log, and cost minutes each here)
  fi
  evaluate "$r"
done

if [ "${CONTROL:-1}" = 1 ]; then
  # The control: as many more *expert* demonstrations as the rounds added (seeds 10000 ...), trained the
  # same way, so what DAgger adds is told apart from what more data adds.
  done_ "$WORK/demos_more" || timed demos_more $D generate-demos --task all --episodes $((DEMOS * ROUNDS)) \
    --seed 10000 "${cameras[@]}" --action-noise 0.3 --out "$WORK/demos_more" --workers "$WORKERS" --resume
  if [ "$TRACK" = state ]; then
    done_ "$WORK/planner_control" || timed planner_control $D train-planner --inputs state --variant base \
      --data "$WORK/demos" --data "$WORK/demos_more" --out "$WORK/planner_control" --resume
  else
    done_ "$WORK/flow_more" || timed flow_more $D extract-flow --in "$WORK/demos_more" \
      --out "$WORK/flow_more" --workers "$WORKERS" --resume
    done_ "$WORK/planner_control" || timed planner_control $D train-planner --data "$WORK/flow" \
      --data "$WORK/flow_more" --out "$WORK/planner_control" --preset cpu --head estimate \
      --init "$WORK/planner_0" --perception-steps "$PERCEPTION" --cache-dir "$WORK/cache" \
      --rollout-every 0 --resume
  fi
  evaluate control
fi

if [ "${LONGER:-0}" -gt 0 ] && [ "$TRACK" = image ]; then
  done_ "$WORK/planner_longer" || timed planner_longer $D train-planner "${data[@]}" \
    --out "$WORK/planner_longer" --preset cpu --head estimate --init "$WORK/planner_$ROUNDS" \
    --perception-steps "$LONGER" --cache-dir "$WORK/cache" --rollout-every 0 --resume
  evaluate longer
fi

$PY - "$RES" "$TIMES" "$TRACK" "$BETA" <<'PY'
import json, sys
from pathlib import Path
from dsdyn.io.reports import paired_difference
res, times, track, beta = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], float(sys.argv[4])
rounds = []
folders = sorted(res.glob("round_[0-9]*"), key=lambda p: int(p.name.split("_")[1]))
for folder in folders + sorted(res.glob("round_control")) + sorted(res.glob("round_longer")):
    cells = {task: by_delay["0"] for task, by_delay in json.loads((folder / "results.json").read_text())["summary"].items()}
    wins, trials = sum(c["successes"] for c in cells.values()), sum(c["trials"] for c in cells.values())
    rounds.append({
        "round": folder.name.split("_")[1],
        "successes": wins,
        "trials": trials,
        "success_rate": wins / trials,
        "first_stage_rate": sum(c["milestone_rate"] * c["trials"] for c in cells.values()) / trials,
        "per_task": {task: c["success_rate"] for task, c in cells.items()},
    })
def paired(new, old):
    """Mean paired difference in success (points) over shared (task, seed), with a 95% interval."""
    new_rows, old_rows = (json.loads((res / f"round_{n}" / "results.json").read_text())["episodes"] for n in (new, old))
    diff = paired_difference(new_rows, old_rows)
    return {"minus": f"round_{old}", "points": 100 * diff["mean"], "ci95": [100 * x for x in diff["ci95"]]}

for r in rounds[1:]:
    r["paired_vs_round_0"] = paired(r["round"], "0")
last = [r["round"] for r in rounds if r["round"].isdigit()][-1]
for r in rounds:
    if not r["round"].isdigit() and last != "0":  # the control and the longer arm, against the last round
        r["paired_vs_last_round"] = paired(r["round"], last)
stages = [json.loads(line) for line in times.read_text().splitlines() if line.strip()] if times.exists() else []
summary = {"track": track, "beta": beta, "delay": 0, "rounds": rounds, "stages": stages}
(res / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
for r in rounds:
    diff = r.get("paired_vs_round_0")
    vs = f"; {diff['points']:+.1f} points [{diff['ci95'][0]:+.1f}, {diff['ci95'][1]:+.1f}] paired vs round 0" if diff else ""
    print(f"round {r['round']}: {r['successes']}/{r['trials']} = {r['success_rate']:.1%} success, "
          f"first stage {r['first_stage_rate']:.0%}{vs}")
PY
