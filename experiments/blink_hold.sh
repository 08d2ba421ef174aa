#!/usr/bin/env bash
# Does standing the last good frame in for a dark one help under blinking light? The headline planner
# alone (dsdyn-no-refiner) at delay 2, K = 5, on every task: clean, blink, and blink with
# --hold-dark-frames, the same seeds (paired), 10 episodes a task; also clean and low-light with the hold,
# where it should change nothing (no sudden drop of light; low-light is dark from the first frame).
#   experiments/blink_hold.sh WORK   (WORK: a benchmarks/planner_recipe.sh folder with planner_full)
#   (EPISODES=10 SEED=700000 RESULTS=experiments/results/blink_hold from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/blink_hold.sh WORK}
EPISODES=${EPISODES:-10}
SEED=${SEED:-700000}
RESULTS=${RESULTS:-experiments/results/blink_hold}
OUT=$WORK/blink_hold
D=.venv/bin/dsdyn
run() {  # run NAME [eval options]
  local name=$1
  shift
  [ -f "$OUT/$name/results.json" ] || $D eval --method dsdyn-no-refiner --planner "$WORK/planner_full" --tasks all \
    --episodes "$EPISODES" --delay 2 --execute 5 --seed "$SEED" --workers 2 --out "$OUT/$name" --resume "$@"
}
run clean
run clean_hold --hold-dark-frames
run blink --perturb blink
run blink_hold --perturb blink --hold-dark-frames
run low-light_hold --perturb low-light --hold-dark-frames
run low-light --perturb low-light
mkdir -p "$RESULTS"
.venv/bin/python - "$OUT" "$RESULTS" <<'PY'
import json, sys
from pathlib import Path
import numpy as np
out, res = Path(sys.argv[1]), Path(sys.argv[2])
runs = {p.name: {e["key"]: e for e in json.loads((p / "results.json").read_text())["episodes"]} for p in sorted(out.iterdir()) if (p / "results.json").exists()}
def paired(a, b):
    d = np.array([runs[a][k]["success"] - runs[b][k]["success"] for k in runs[a]], float)
    m, se = d.mean() * 100, d.std(ddof=1) / np.sqrt(len(d)) * 100
    return [round(m, 1), round(m - 1.96 * se, 1), round(m + 1.96 * se, 1)]
summary = {
    "success": {n: round(100 * np.mean([e["success"] for e in r.values()]), 1) for n, r in runs.items()},
    "episodes": {n: len(r) for n, r in runs.items()},
    "frames_held_mean": {n: round(float(np.mean([e.get("frames_held", 0) for e in r.values()])), 1) for n, r in runs.items()},
    "paired": {"blink_hold - blink": paired("blink_hold", "blink"), "blink - clean": paired("blink", "clean"),
               "blink_hold - clean": paired("blink_hold", "clean"), "low-light_hold - low-light": paired("low-light_hold", "low-light"),
               "clean_hold - clean": paired("clean_hold", "clean")},
}
(res / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
print(json.dumps(summary, indent=1))
PY
