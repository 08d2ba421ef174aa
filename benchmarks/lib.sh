# Shared by the benchmark scripts (source it after `cd` to the repository root):
#   done_ DIR            a finished stage: DIR has its manifest (stages write it last)
#   timed NAME cmd...    run a stage with its log at $WORK/NAME.log; append its wall time to $TIMES
#                        (a JSON line); on failure, name the log and show its tail
#   refiner_curves OUT RES  the learning curves of every finished OUT/refiner and OUT/refiner_* run, into RES
# shellcheck shell=bash
[ -x .venv/bin/dsdyn ] || make setup
D=.venv/bin/dsdyn
PY=.venv/bin/python
done_() { [ -f "$1/manifest.json" ]; }
timed() {
  local name=$1 start
  shift
  start=$(date +%s)
  "$@" > "$WORK/$name.log" 2>&1 || { echo "$name failed; see $WORK/$name.log" >&2; tail -5 "$WORK/$name.log" >&2; return 1; }
  echo "{\"stage\": \"$name\", \"seconds\": $(($(date +%s) - start))}" >> "$TIMES"
}
refiner_curves() {
  local runs=() r
  for r in "$1"/refiner/ "$1"/refiner_*/; do done_ "$r" && runs+=("${r%/}"); done
  $PY benchmarks/refiner_curves.py "$2" "${runs[@]}"
}
