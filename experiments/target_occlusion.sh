#!/usr/bin/env bash
# How much of the moving target does the perception need? The headline planner alone
# (dsdyn-no-refiner) at delay 2, K = 5, on every task and the DynBench table's seeds: clean, the box
# occlusion (`occlusion=F`, a grey box over F of the image, which at 0.7 leaves the target in view in 15%
# of frames, experiments/occlusion_visibility.py), and `target-occlusion=F` (F of the target's own
# pixels hidden in every frame, the rest in view), each paired with clean episode by episode.
#   experiments/target_occlusion.sh WORK [PLANNER=WORK/planner_full]
#   (EPISODES=10 SHARES="0.2 0.5 0.7" from the environment)
# WORK is a benchmarks/planner_recipe.sh folder. Runs land in WORK/target_occlusion (each skipped once
# finished); writes experiments/results/target_occlusion.json.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/target_occlusion.sh WORK [PLANNER]}
PLANNER=${2:-$WORK/planner_full}
EPISODES=${EPISODES:-10}
SHARES=${SHARES:-0.2 0.5 0.7}
OUT=$WORK/target_occlusion
D=.venv/bin/dsdyn
run() {  # run NAME [eval options]
  local name=$1
  shift
  [ -f "$OUT/$name/results.json" ] || $D eval --method dsdyn-no-refiner --planner "$PLANNER" --tasks all \
    --episodes "$EPISODES" --delay 2 --execute 5 --workers 2 --out "$OUT/$name" --resume "$@" \
    > "$OUT/$name.log" 2>&1
}
mkdir -p "$OUT"
run clean
for share in $SHARES; do
  run "target-occlusion=$share" --perturb "target-occlusion=$share"
done
run occlusion=0.7 --perturb occlusion=0.7
.venv/bin/python - "$OUT" "EPISODES=$EPISODES SHARES=\"$SHARES\" experiments/target_occlusion.sh $WORK $PLANNER" <<'PY'
import json, sys
from pathlib import Path
from dsdyn.io.reports import paired_difference
out, command = Path(sys.argv[1]), sys.argv[2]
runs = {
    p.name: json.loads((p / "results.json").read_text())["episodes"]
    for p in sorted(out.iterdir())
    if (p / "results.json").is_file()
}
rate = lambda eps: sum(e["success"] for e in eps) / len(eps)
result = {
    "command": command,
    "machine": "2 CPU cores, no GPU",
    "episodes_per_condition": len(runs["clean"]),
    "success": {name: rate(eps) for name, eps in runs.items()},
    "first_stage": {name: sum(e["milestone"] for e in eps) / len(eps) for name, eps in runs.items()},
    "minus_clean": {name: paired_difference(eps, runs["clean"]) for name, eps in runs.items() if name != "clean"},
}
path = Path("experiments/results/target_occlusion.json")
path.write_text(json.dumps(result, indent=1) + "\n")
print(json.dumps({k: result[k] for k in ("success", "minus_clean")}, indent=1))
PY
