#!/usr/bin/env bash
# The recipe's planner (train-planner's defaults: the cpu preset, the estimate head) trained on one process
# with torch's threads on every core, against PROCS processes of one thread each (torchrun, gloo: each draws
# its share of every batch and reads its share of the estimate pass), from the same cache, each run alone;
# then each alone in closed loop at delay 0 (TRIALS a task, the same seeds: paired). On 2 cores a
# perception step on two threads is only 1.2x one on one thread, while two one-thread processes side by
# side each run as fast as one alone (benchmarks/planner_speed.py with OMP_NUM_THREADS=1, twice at once).
#   benchmarks/planner_procs.sh WORK   (WORK: a benchmarks/planner_recipe.sh folder: flow, cache)
#   (PROCS=2 TRIALS=50 WORKERS=2 RESULTS=benchmarks/results/planner_procs from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, timed, $D, $PY
WORK=${1:?usage: benchmarks/planner_procs.sh WORK}
PROCS=${PROCS:-2}
TRIALS=${TRIALS:-50}
WORKERS=${WORKERS:-2}
RESULTS=${RESULTS:-benchmarks/results/planner_procs}
OUT=$WORK/planner_procs
mkdir -p "$OUT" "$RESULTS"
TIMES=$OUT/timing.jsonl
train=(train-planner --data "$WORK/flow" --preset cpu --variant full --head estimate --cache-dir "$WORK/cache" --resume)
done_ "$OUT/procs1" || timed train_procs1 $D "${train[@]}" --out "$OUT/procs1"
done_ "$OUT/procs$PROCS" || timed "train_procs$PROCS" env OMP_NUM_THREADS=1 DSDYN_DDP_BACKEND=gloo \
  .venv/bin/torchrun --standalone --nproc-per-node "$PROCS" -m dsdyn "${train[@]}" --out "$OUT/procs$PROCS"
for p in 1 "$PROCS"; do
  done_ "$OUT/eval_procs$p" || timed "eval_procs$p" $D eval --method dsdyn-no-refiner --planner "$OUT/procs$p" \
    --tasks all --episodes "$TRIALS" --delay 0 --workers "$WORKERS" --out "$OUT/eval_procs$p" --resume
done
$PY - "$OUT" "$RESULTS" "$PROCS" <<'PY'
import json, sys
from pathlib import Path
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.reports import paired_difference, rate
out, res, procs = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
wall = {}
for line in (out / "timing.jsonl").read_text().splitlines():
    row = json.loads(line)
    wall[row["stage"]] = wall.get(row["stage"], 0) + row["seconds"]
runs = {}
for p in ("1", procs):
    manifest = json.loads((out / f"procs{p}" / "manifest.json").read_text())
    episodes = json.loads((out / f"eval_procs{p}" / "results.json").read_text())["episodes"]
    runs[p] = {
        "world_size": manifest["world_size"],
        "wall_s": wall.get(f"train_procs{p}"),
        "parts_s": manifest["seconds"],
        "target_err_val_cm": manifest["final"].get("perception_val_target_pos_err_cm"),
        "success_d0": rate(episodes),
        "episodes": episodes,
    }
summary = {
    "machine": "2 CPU cores, no GPU",
    "runs": {p: {k: v for k, v in r.items() if k != "episodes"} for p, r in runs.items()},
    "speedup_wall": runs["1"]["wall_s"] / runs[procs]["wall_s"],
    "paired_success_procs_minus_one": paired_difference(runs[procs]["episodes"], runs["1"]["episodes"]),
}
write_json_atomic(res / "summary.json", summary)
print(json.dumps(summary, indent=1))
PY
