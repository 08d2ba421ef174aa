#!/usr/bin/env bash
# extract-flow --workers 2 with its pool workers on one thread (this tree) against the same command at
# BASE, whose workers ran OpenCV and torch at their defaults: ROUNDS alternating rounds on TASKS x
# EPISODES demonstrations, wall seconds each, saved as JSON. Measured at 5acbc7f against 0c7ad18: 0.98x,
# no gain, so the initializer was taken out again.
#   git checkout 5acbc7f && experiments/flow_worker_threads.sh 0c7ad18
#   (TASKS=conveyor_pick,rolling_ball,conveyor_sort EPISODES=12 ROUNDS=2
#    RESULTS=experiments/results/flow_worker_threads.json from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${1:?usage: experiments/flow_worker_threads.sh BASE}
TASKS=${TASKS:-conveyor_pick,rolling_ball,conveyor_sort}
EPISODES=${EPISODES:-12}
ROUNDS=${ROUNDS:-2}
RESULTS=${RESULTS:-experiments/results/flow_worker_threads.json}
PY=$PWD/.venv/bin/python
TMP=$(mktemp -d)
trap 'git worktree remove --force "$TMP/base" >/dev/null 2>&1 || true; rm -rf "$TMP"' EXIT
git worktree add --detach "$TMP/base" "$BASE" >/dev/null
$PY -m dsdyn generate-demos --task "$TASKS" --episodes "$EPISODES" --out "$TMP/demos" --workers 2 >/dev/null
run() {  # run NAME SRC: seconds of one extract-flow with the package from SRC
  local start=$(date +%s.%N)
  PYTHONPATH=$2 $PY -m dsdyn extract-flow --in "$TMP/demos" --out "$TMP/flow_$1" --workers 2 --overwrite >/dev/null
  echo "$(date +%s.%N) - $start" | bc
}
base=() new=()
for _ in $(seq "$ROUNDS"); do base+=("$(run base "$TMP/base")"); new+=("$(run new "$PWD")"); done
mkdir -p "$(dirname "$RESULTS")"
$PY - "$RESULTS" "$BASE" "$(git rev-parse --short HEAD)" "$TASKS" "$EPISODES" "${base[*]}" "${new[*]}" <<'PY'
import json, sys
out, base, head, tasks, episodes, b, n = sys.argv[1:]
b, n = [float(x) for x in b.split()], [float(x) for x in n.split()]
result = {
    "command": "extract-flow --workers 2", "tasks": tasks.split(","), "episodes_per_task": int(episodes),
    "base": base, "new": head + " (pool workers on one thread)",
    "seconds_base": b, "seconds_new": n, "speedup": round(min(b) / min(n), 3),
}
open(out, "w").write(json.dumps(result, indent=2) + "\n")
print(json.dumps(result, indent=2))
PY
