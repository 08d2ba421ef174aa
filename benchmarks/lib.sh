# Shared by the benchmark scripts (source it after `cd` to the repository root):
#   done_ DIR            a finished stage: DIR has its manifest (stages write it last)
#   timed NAME cmd...    run a stage with its log at $WORK/NAME.log; append its wall time to $TIMES
#                        (a JSON line); on failure, name the log and show its tail
#   refiner_curves OUT RES  the learning curves of every finished OUT/refiner and OUT/refiner_* run, into RES
#   queue, run_queue     stages side by side (below)
# shellcheck shell=bash
[ -x .venv/bin/dsdyn ] || make setup
D=${DSDYN:-.venv/bin/dsdyn}  # DSDYN: another dsdyn command to run
PY=.venv/bin/python
done_() { [ -f "$1/manifest.json" ]; }
timed() {
  local name=$1 start
  shift
  start=$(date +%s)
  "$@" > "$WORK/$name.log" 2>&1 || { echo "$name failed; see $WORK/$name.log" >&2; tail -5 "$WORK/$name.log" >&2; return 1; }
  echo "{\"stage\": \"$name\", \"seconds\": $(($(date +%s) - start)), \"start\": $start}" >> "$TIMES"
}
refiner_curves() {
  local runs=() r
  for r in "$1"/refiner/ "$1"/refiner_*/; do done_ "$r" && runs+=("${r%/}"); done
  $PY benchmarks/refiner_curves.py "$2" "${runs[@]}"
}
# A stage queue, for scripts whose stages can run side by side (benchmarks/eval_table.sh):
#   queue OUT [NEEDS...] -- cmd...   a stage that writes the folder OUT (skipped when OUT is finished),
#                                    to start once every NEEDS folder is
#   run_queue SLOTS                  run the queued stages, SLOTS at once, each as soon as what it needs
#                                    is finished, earliest queued first; after a failure it starts no
#                                    more, waits for the running ones and returns 1
queued_out=() queued_needs=() queued_cmd=()
queue() {
  local out=$1 needs=()
  shift
  while [ "$1" != -- ]; do needs+=("$1"); shift; done
  shift
  done_ "$out" && return 0
  queued_out+=("$out") queued_needs+=("${needs[*]}") queued_cmd+=("$(printf '%q ' "$@")")
}
run_queue() {
  local slots=$1 i n ready pid failed=0 pending=("${!queued_out[@]}") rest
  local -A running=()  # pid -> queued stage
  while [ ${#pending[@]} -gt 0 ] || [ ${#running[@]} -gt 0 ]; do
    rest=()
    for i in "${pending[@]}"; do
      ready=$(( ${#running[@]} < slots && failed == 0 ))
      for n in ${queued_needs[i]}; do done_ "$n" || ready=0; done
      if [ "$ready" = 1 ]; then
        eval "${queued_cmd[i]}" &
        running[$!]=$i
      else
        rest+=("$i")
      fi
    done
    pending=("${rest[@]}")
    if [ ${#running[@]} = 0 ]; then  # nothing left that could finish what the rest need
      [ $failed = 1 ] || for i in "${pending[@]}"; do
        echo "${queued_out[i]} needs ${queued_needs[i]}, which no queued stage makes" >&2
      done
      break
    fi
    wait -n -p pid "${!running[@]}" || failed=1
    unset "running[$pid]"
  done
  queued_out=() queued_needs=() queued_cmd=()
  [ $failed = 0 ] && [ ${#pending[@]} = 0 ]
}
