"""Would the refiner's offline buffer read the same estimates from the recorded flow as from live flow?

    python experiments/recorded_flow_estimates.py WORK [--demos 4]
        [--out experiments/results/recorded_flow_estimates.json]

`train-refiner` steps every demonstration through the frozen planner's perception, flow made live from
the recorded frames (`PlannerInputs.observe`, as at run time). extract-flow already holds that flow,
stored as float16, and the planner's training read it through the perception once more (its estimate
pass). Before a refiner takes estimates from there instead of making them again (most of its offline
buffer's time), this measures what that changes: on the first DEMOS demonstrations of every task of
WORK (benchmarks/planner_recipe.sh's: WORK/flow, WORK/planner_full), the live flow against the recorded
one, and the perception's estimates from each (`PlannerPolicy.estimate_objects_batch`, the same batches),
beside the perception's own error (its estimate of the moving target's position against the simulator's).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.flow_episodes import load_flow_manifest, read_listed_flow_episode
from dsdyn.models.inputs import observed_objects
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.stages.train_refiner import demo_observation

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--demos", type=int, default=4, help="demonstrations a task")
    parser.add_argument("--out", type=Path, default=RESULTS / "recorded_flow_estimates.json")
    args = parser.parse_args()
    policy = PlannerPolicy(*load_planner(args.work / "planner_full"))
    cams = policy.cfg.cameras
    manifest = load_flow_manifest(args.work / "flow")
    source = Path(manifest["source"]["path"])
    flow_diff, est_diff, target_diff, target_err, frames = [], [], [], [], 0
    for task in TASKS:
        entries = [e for e in manifest["episodes"] if e["task"] == task and e["success"]][: args.demos]
        for entry in entries:
            ep = read_listed_flow_episode(args.work / "flow", entry, source, cameras=cams)
            inputs = PlannerInputs(policy.cfg)
            live = [inputs.observe(demo_observation(ep, t)) for t in range(len(ep))]
            recorded = [dict(o, flow={c: ep.flow[c][t] for c in cams}) for t, o in enumerate(live)]
            flow_diff.append(
                max(np.abs(o["flow"][c] - r["flow"][c]).max() for o, r in zip(live, recorded) for c in cams)
            )
            a, b = policy.estimate_objects_batch(live), policy.estimate_objects_batch(recorded)
            est_diff.append(np.abs(a - b)[:, PROPRIO_DIM:])
            k = 10 * TASKS[task].tracked.index(TASKS[task].moving) + PROPRIO_DIM  # the target's position
            truth = np.stack([observed_objects(o) for o in live])
            target_diff.append(np.linalg.norm(a[:, k : k + 3] - b[:, k : k + 3], axis=1))
            target_err.append(np.linalg.norm(a[:, k : k + 3] - truth[:, k : k + 3], axis=1))
            frames += len(ep)
    est = np.concatenate(est_diff)
    result = {
        "work": str(args.work),
        "demonstrations": len(flow_diff),
        "frames": frames,
        "flow_largest_difference_px": float(max(flow_diff)),
        "estimate_largest_difference": float(est.max()),
        "estimate_mean_difference": float(est.mean()),
        "target_position_difference_cm": {
            "mean": float(100 * np.concatenate(target_diff).mean()),
            "max": float(100 * np.concatenate(target_diff).max()),
        },
        "target_position_error_cm_live": float(100 * np.concatenate(target_err).mean()),
    }
    write_json_atomic(args.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
