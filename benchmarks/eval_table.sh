#!/usr/bin/env bash
# The eval issue's table: every method of `dsdyn eval --list-methods`, every task, delays 0..4, horizon
# K = 5, EPISODES trials per task and delay (10: 50 per task; the expert 5 x EPISODES at delay 0).
# Planners: the cpu preset of benchmarks/planner_recipe.sh (100 noisy demos per task), one per variant,
# trained here when missing. Refiners: one RL and one SFT refiner over all nine tasks on the
# full planner (REFINER_STEPS environment steps, SFT_STEPS gradient steps, trained at delay 2).
# Every stage resumes, so the script can be rerun after a kill; finished rows are kept.
#   benchmarks/eval_table.sh [WORK=data/bench_planner]
#   (EPISODES, WORKERS, REFINER_STEPS, SFT_STEPS from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
source benchmarks/lib.sh  # done_, $D, $PY
WORK=${1:-data/bench_planner}
EPISODES=${EPISODES:-10}
WORKERS=${WORKERS:-2}
REFINER_STEPS=${REFINER_STEPS:-4000}
SFT_STEPS=${SFT_STEPS:-2000}
OUT=data/eval_table
RES=benchmarks/results/eval_table
ARGS=(--tasks all --episodes "$EPISODES" --delay 0,1,2,3,4 --execute 5 --workers "$WORKERS" --resume)

for variant in base no-flow full no-future direct-flow frame-stack; do
  EVAL=0 WORKERS="$WORKERS" benchmarks/planner_recipe.sh "$WORK" "$variant"
done
REFINE=(--planner "$WORK/planner_full" --task all --demos "$WORK/demos" --delay 2 --execute 5 --eval-every 2000
        --eval-episodes 2)
done_ "$OUT/refiner_rl" || $D train-refiner "${REFINE[@]}" --env-steps "$REFINER_STEPS" --out "$OUT/refiner_rl" --resume
done_ "$OUT/refiner_sft" || $D train-refiner "${REFINE[@]}" --mode sft --sft-steps "$SFT_STEPS" --out "$OUT/refiner_sft" \
  --resume

planner_for() {  # the planner variant each method needs (dsdyn eval --list-methods)
  case "$1" in
    pi05|naive|dynamicvla|rtc) echo base;;
    vlash|dsdyn-no-flow) echo no-flow;;
    dsdyn|dsdyn-no-refiner|refiner-sft) echo full;;
    *) echo "${1#dsdyn-}";;
  esac
}
$D eval --method expert --tasks all --episodes $((EPISODES * 5)) --delay 0 --workers "$WORKERS" --out $OUT/expert --resume
runs=(expert pi05 naive dynamicvla rtc vlash dsdyn refiner-sft dsdyn-no-refiner dsdyn-no-future dsdyn-direct-flow
      dsdyn-frame-stack dsdyn-no-flow)
for m in "${runs[@]:1}"; do
  extra=()
  [ "$m" = dsdyn ] && extra=(--refiner "$OUT/refiner_rl")
  [ "$m" = refiner-sft ] && extra=(--refiner "$OUT/refiner_sft")
  $D eval --method "$m" --planner "$WORK/planner_$(planner_for "$m")" "${extra[@]}" "${ARGS[@]}" --out "$OUT/$m"
done
$D eval report "${runs[@]/#/$OUT/}" --out "$RES"
for m in "${runs[@]}"; do
  .venv/bin/python -c "import json,sys; r=json.load(open('$OUT/$m/results.json')); r.pop('episodes'); json.dump(r, sys.stdout, indent=1)" \
    > "$RES/$m.json"
done
.venv/bin/python - "$OUT" "$RES" <<'PY'
import json, sys
from pathlib import Path
out, res = Path(sys.argv[1]), Path(sys.argv[2])
runs = {}
for mode in ("rl", "sft"):
    manifest = json.loads((out / f"refiner_{mode}/manifest.json").read_text())
    runs[mode] = {
        "command": manifest["command"],
        "final": manifest["final"],
        "timing": manifest["timing"],
        "curve": [json.loads(line) for line in (out / f"refiner_{mode}/metrics.jsonl").read_text().splitlines()],
    }
(res / "refiners.json").write_text(json.dumps(runs, indent=1) + "\n")
PY
