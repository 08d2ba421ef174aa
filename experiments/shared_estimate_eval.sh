#!/usr/bin/env bash
# Closed loop before and after PlannerAgent's shared estimate (the planner and a refiner on estimates
# reading the images once a step): `dsdyn eval --method dsdyn` of the same planner and refiner on the same
# seeds from commit BEFORE (a temporary worktree) and from this tree, episode by episode.
#   experiments/shared_estimate_eval.sh [PLANNER=artifacts/quickstart/planner] [REFINER=artifacts/quickstart/refiner]
#   (BEFORE=9486495 TASKS=conveyor_pick,dynamic_drop EPISODES=10 DELAYS=0,4 from the environment)
# Writes experiments/results/shared_estimate_eval.json.
set -euo pipefail
cd "$(dirname "$0")/.."
PLANNER=$(realpath "${1:-artifacts/quickstart/planner}")
REFINER=$(realpath "${2:-artifacts/quickstart/refiner}")
BEFORE=${BEFORE:-9486495}
TASKS=${TASKS:-conveyor_pick,dynamic_drop}
EPISODES=${EPISODES:-10}
DELAYS=${DELAYS:-0,4}
PY="$PWD/.venv/bin/python"  # not realpath: that would leave the venv
OUT=$(mktemp -d)
trap 'git worktree remove --force "$OUT/before_tree" 2>/dev/null || true; rm -rf "$OUT"' EXIT
git worktree add -q --detach "$OUT/before_tree" "$BEFORE"
run() {  # run NAME DIR: the eval from the code in DIR
  (cd "$2" && "$PY" -m dsdyn eval --method dsdyn --planner "$PLANNER" --refiner "$REFINER" --tasks "$TASKS" \
    --episodes "$EPISODES" --delay "$DELAYS" --workers 2 --out "$OUT/$1" > "$OUT/$1.log" 2>&1)
}
run before "$OUT/before_tree" || { tail -5 "$OUT/before.log"; exit 1; }
run after "$PWD" || { tail -5 "$OUT/after.log"; exit 1; }
"$PY" - "$OUT" "$BEFORE" <<'PY'
import json, sys
from pathlib import Path
out, before = Path(sys.argv[1]), sys.argv[2]
rows = {k: {r["key"]: r for r in json.loads((out / k / "results.json").read_text())["episodes"]} for k in ("before", "after")}
keys = sorted(rows["before"])
succ = {k: sum(rows[k][e]["success"] for e in keys) for k in rows}
same = sum(rows["before"][e]["success"] == rows["after"][e]["success"] for e in keys)
steps = sum(rows["before"][e]["steps"] == rows["after"][e]["steps"] for e in keys)
secs = {k: sum(rows[k][e]["seconds"] for e in keys) for k in rows}
result = {"before_commit": before, "episodes": len(keys), "successes": succ, "same_outcome": same,
          "same_length": steps, "episode_seconds": secs}
Path("experiments/results/shared_estimate_eval.json").write_text(json.dumps(result, indent=1))
print(json.dumps(result, indent=1))
PY
