#!/usr/bin/env bash
# Does the refiner's offline buffer from the planner's estimate pass change what the default refiner
# learns? The DynBench table's default refiner (DAgger on the perception's estimates, all nine tasks,
# d = 4, K = 4) trained twice on the same planner and demonstrations, its offline half read live
# (--no-planner-estimates) and from the planner's estimates.npz, then `dsdyn eval --method dsdyn` of
# each on the table's seeds (EPISODES a task and delay), paired episode by episode.
#   experiments/refiner_planner_estimates.sh WORK [PLANNER=WORK/planner_full]
#   (EPISODES=10 DELAYS=0,1,2,3,4 WORKERS=2 from the environment)
# WORK is a benchmarks/planner_recipe.sh folder (WORK/demos); the planner must hold estimates.npz
# (train-planner --resume on a finished run from before writes it). Runs land in WORK/estimates_study;
# writes experiments/results/refiner_planner_estimates.json.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:?usage: experiments/refiner_planner_estimates.sh WORK [PLANNER]}
PLANNER=${2:-$WORK/planner_full}
EPISODES=${EPISODES:-10}
DELAYS=${DELAYS:-0,1,2,3,4}
WORKERS=${WORKERS:-2}
D=".venv/bin/dsdyn"
OUT="$WORK/estimates_study"
mkdir -p "$OUT"
[ -f "$PLANNER/estimates.npz" ] || { echo "$PLANNER has no estimates.npz: run train-planner --resume on it" >&2; exit 2; }
REFINE=(--planner "$PLANNER" --task all --demos "$WORK/demos" --delay 4 --execute 4 --eval-every 10000
  --eval-episodes 1)  # benchmarks/eval_table.sh's DEFAULT_REFINE
for way in live planner-estimates; do
  if [ ! -f "$OUT/refiner_$way/manifest.json" ]; then
    start=$SECONDS
    $D train-refiner "${REFINE[@]}" "--$([ $way = live ] && echo no-)planner-estimates" \
      --out "$OUT/refiner_$way" --resume > "$OUT/refiner_$way.log" 2>&1
    echo $((SECONDS - start)) > "$OUT/refiner_$way.seconds"  # the whole command, start-up included
  fi
  [ -f "$OUT/eval_$way/results.json" ] ||
    $D eval --method dsdyn --planner "$PLANNER" --refiner "$OUT/refiner_$way" --tasks all \
      --episodes "$EPISODES" --delay "$DELAYS" --execute 5 --workers "$WORKERS" --out "$OUT/eval_$way" \
      --overwrite > "$OUT/eval_$way.log" 2>&1
done
.venv/bin/python - "$OUT" "$EPISODES" "$DELAYS" "$PLANNER" <<'PY'
import json, sys
from pathlib import Path
from dsdyn.io.reports import paired_difference
out = Path(sys.argv[1])
eps = {w: json.loads((out / f"eval_{w}" / "results.json").read_text())["episodes"] for w in ("live", "planner-estimates")}
runs = {w: json.loads((out / f"refiner_{w}" / "manifest.json").read_text()) for w in eps}
key = lambda r: (r["task"], r["seed"], r["delay"])
live = {key(r): r["success"] for r in eps["live"]}
result = {
    "command": f"EPISODES={sys.argv[2]} DELAYS={sys.argv[3]} experiments/refiner_planner_estimates.sh {out.parent} {sys.argv[4]}",
    "machine": "2 CPU cores, no GPU",
    "episodes": len(live),
    "success": {w: sum(r["success"] for r in e) / len(e) for w, e in eps.items()},
    "planner_estimates_minus_live": paired_difference(eps["planner-estimates"], eps["live"]),
    "same_outcome": sum(live[key(r)] == r["success"] for r in eps["planner-estimates"]),
    "training": {
        w: {
            "command_seconds": int(p.read_text()) if (p := out / f"refiner_{w}.seconds").is_file() else None,
            "timing": m["timing"],
            "final_success_rate": m["final"].get("success_rate"),
        }
        for w, m in runs.items()
    },
}
Path("experiments/results/refiner_planner_estimates.json").write_text(json.dumps(result, indent=1) + "\n")
print(json.dumps(result, indent=1))
PY
