"""What batching the perception across episodes would buy eval and train-refiner: the estimate-head
planner's `estimate_objects` one frame at a time (what the runtime does at every step of a refiner on
estimates) against `estimate_objects_batch` at batch B over the same frames, on one thread (an eval
worker's), with oneDNN on and off, and how far the batched estimates are from the one-at-a-time ones.

    python experiments/perception_batching.py WORK [--frames 160] [--batches 2,5,8,16]

WORK is a benchmarks/planner_recipe.sh folder (WORK/planner_full, WORK/demos). Prints ms a frame and the
largest difference; saves experiments/results/perception_batching.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from dsdyn.io.checkpoints import load_planner
from dsdyn.io.episodes import iter_episodes
from dsdyn.models.policy import PlannerPolicy, small_batch_convolutions
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.stages.train_refiner import demo_observation

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--frames", type=int, default=160)
    parser.add_argument("--batches", default="2,5,8,16")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = PlannerPolicy(*load_planner(args.work / "planner_full"))
    frames: list[dict] = []
    for ep in iter_episodes(args.work / "demos", tasks=("rolling_ball",), cameras=policy.cfg.cameras):
        inputs = PlannerInputs(policy.cfg)
        frames += [inputs.observe(demo_observation(ep, t)) for t in range(len(ep))]
        if len(frames) >= args.frames:
            break
    frames = frames[: args.frames]
    start = time.perf_counter()
    one = np.stack([policy.estimate_objects(o) for o in frames])
    single = (time.perf_counter() - start) / len(frames) * 1e3
    rows = {"frames": len(frames), "one_at_a_time_ms": single, "batched": {}}
    print(f"one at a time: {single:.2f} ms a frame", flush=True)
    for b in (int(x) for x in args.batches.split(",")):
        for onednn in (False, True):
            with small_batch_convolutions(policy.device) if not onednn else torch.no_grad():
                start = time.perf_counter()
                many = policy.estimate_objects_batch(frames, batch=b)
                ms = (time.perf_counter() - start) / len(frames) * 1e3
            diff = float(np.abs(many - one).max())
            rows["batched"][f"b{b}_onednn_{'on' if onednn else 'off'}"] = {"ms": ms, "max_diff": diff}
            print(
                f"batch {b:2d} oneDNN {'on ' if onednn else 'off'}: {ms:.2f} ms a frame "
                f"(x{single / ms:.1f}), largest difference {diff:.1e}",
                flush=True,
            )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "perception_batching.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
