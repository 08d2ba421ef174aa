#!/usr/bin/env bash
# A LeRobot policy as dsdyn's slow stream, end to end on CPU (resumable): the quickstart's demonstrations
# exported (dsdyn export lerobot), LeRobot's ACT trained briefly on them in the side environment
# (scripts/lerobot_env.sh), served over openpi's protocol (benchmarks/lerobot_serve.py), and evaluated by
# dsdyn eval under two schemes (pi05: synchronous; naive: asynchronous chunks) at delays 0 and 4 on the
# quickstart's tasks and seeds, then reported beside the quickstart's own runs (make quickstart first):
#   benchmarks/lerobot_policy.sh [WORK=data/lerobot_act]
#   (DATASET=data/quickstart/demos QUICK=artifacts/quickstart STEPS=2000 EPISODES=10 PORT=8765
#    SIDE=.lerobot-env/bin/python RESULTS=benchmarks/results/lerobot_policy from the environment)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/lerobot_act}
DATASET=${DATASET:-data/quickstart/demos}
QUICK=${QUICK:-artifacts/quickstart}
STEPS=${STEPS:-2000}
PORT=${PORT:-8765}
SIDE=${SIDE:-.lerobot-env/bin/python}
RESULTS=${RESULTS:-benchmarks/results/lerobot_policy}
TASKS=conveyor_pick,dynamic_drop  # the quickstart's
mkdir -p "$WORK/eval"
TIMES=$WORK/timing.jsonl
source benchmarks/lib.sh
[ -x "$SIDE" ] || { echo "lerobot_policy.sh: no $SIDE; make the side environment with scripts/lerobot_env.sh" >&2; exit 2; }
"$SIDE" -c 'import websockets, msgpack, openpi_client, accelerate' 2>/dev/null || {
  "$SIDE" -m pip install -q websockets msgpack accelerate
  "$SIDE" -m pip install -q --no-deps openpi-client==0.1.2
}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1

done_ "$WORK/export" || timed export $D export lerobot "$DATASET" "$WORK/export" --overwrite
CKPT=$WORK/act/checkpoints/last/pretrained_model
if [ ! -f "$CKPT/model.safetensors" ]; then
  rm -rf "$WORK/act"  # lerobot-train refuses an existing folder; a killed run starts over
  # ACT at the export's 64 px, its backbone from scratch (nothing is downloaded), chunks of 8 actions
  timed train_act "$SIDE" -m lerobot.scripts.lerobot_train --dataset.repo_id=dsdyn/quickstart \
    --dataset.root="$WORK/export" --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
    --policy.pretrained_backbone_weights=null --policy.chunk_size=8 --policy.n_action_steps=8 \
    --policy.dim_model=128 --policy.dim_feedforward=512 --steps="$STEPS" --batch_size=8 --num_workers=0 \
    --save_freq="$STEPS" --log_freq=100 --output_dir="$WORK/act" --wandb.enable=false
fi

"$SIDE" benchmarks/lerobot_serve.py "$CKPT" --port "$PORT" > "$WORK/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 120); do grep -q "^serving" "$WORK/serve.log" && break; sleep 1; done
grep -q "^serving" "$WORK/serve.log" || { echo "the LeRobot server did not start; see $WORK/serve.log" >&2; exit 1; }
sleep 2
for method in pi05 naive; do
  [ -f "$WORK/eval/act_$method/results.json" ] || timed "eval_act_$method" $D eval --method "$method" \
    --planner "openpi://127.0.0.1:$PORT" --tasks "$TASKS" --episodes "${EPISODES:-10}" --delay 0,4 \
    --out "$WORK/eval/act_$method" --resume
done
ours=()
for run in future naive dsdyn; do [ -f "$QUICK/eval/$run/results.json" ] && ours+=("$QUICK/eval/$run"); done
$D eval report "$WORK"/eval/act_* "${ours[@]}" --out "$RESULTS" --overwrite
for method in pi05 naive; do cp "$WORK/eval/act_$method/results.json" "$RESULTS/act_$method.json"; done
cp "$TIMES" "$RESULTS/timing.jsonl"
