"""One control step of `dsdyn` (the planner with a Res-Refiner on its perception's estimates) as eval and
train-refiner run it: `PlannerAgent.act` in live episodes, with the planner and the refiner reading the
images once at a step where both decide (the runtime's way) against each reading them itself (the
reference, `share_estimate=False`), in the same run, episode for episode alternating.

    python benchmarks/agent_step.py WORK [--episodes 4] [--tasks conveyor_pick,rolling_ball,mobile_pour]
        [--schedules 4x4,2x5] [--threads 1,2] [--out benchmarks/results/agent_step.json]

WORK is a benchmarks/planner_recipe.sh folder (WORK/planner_full, an estimate-head planner). The refiner
is train-refiner's default on it (`refiner_config("cpu")`: DAgger's state network on the estimates),
untrained: what a step costs does not depend on its weights. A schedule DxK is the delay and execution
horizon (train-refiner's default recipe 4x4, the table's sweep at d = 2 2x5); threads 1 is an eval
worker's, 2 train-refiner's. Each episode runs the same seed in both modes; their first 20 actions agree to
float rounding (the planner reads the estimate once instead of twice), which the JSON reports.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.configs.train_refiner import refiner_config
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
from dsdyn.models.refiner import Refiner
from dsdyn.runtime.agent import PlannerAgent
from dsdyn.runtime.methods import METHODS

RESULTS = Path(__file__).parent / "results"


def episode(env, agent, seed: int) -> tuple[list[float], list[np.ndarray]]:
    """Seconds of each `agent.act` and the actions of one episode."""
    obs, _ = env.reset(seed=seed)
    agent.reset(seed)
    seconds, actions = [], []
    while True:
        start = time.perf_counter()
        action = agent.act(env.steps, obs, env.gripper_cmd)
        seconds.append(time.perf_counter() - start)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return seconds, actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--episodes", type=int, default=4, help="episodes a task, schedule and mode")
    parser.add_argument("--tasks", default="conveyor_pick,rolling_ball,mobile_pour")
    parser.add_argument("--schedules", default="4x4,2x5", help="delay x execution horizon, comma-separated")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--out", type=Path, default=RESULTS / "agent_step.json")
    args = parser.parse_args()
    policy = PlannerPolicy(*load_planner(args.work / "planner_full"))
    cfg = refiner_config("cpu", planner=args.work / "planner_full")
    refiner = RefinerPolicy(Refiner(cfg.model), perception=policy.estimate_objects)
    rows = {}
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        for schedule in args.schedules.split(","):
            delay, execute = map(int, schedule.split("x"))
            agents = {
                share: PlannerAgent(
                    METHODS["dsdyn"], policy, delay, execute, refiner=refiner, share_estimate=share
                )
                for share in (True, False)
            }
            seconds = {True: [], False: []}
            diffs = []
            for task in args.tasks.split(","):
                env = DynBenchEnv(task, image_size=policy.cfg.image_size, cameras=policy.cfg.cameras)
                for i in range(args.episodes):
                    order = (True, False) if i % 2 == 0 else (False, True)
                    actions = {}
                    for share in order:
                        s, actions[share] = episode(env, agents[share], 1000 + i)
                        seconds[share] += s
                    # the first 20 steps: later, a rounding difference may have grown through the dynamics
                    both = [np.stack(actions[m][:20]) for m in (True, False)]
                    diffs.append(float(np.abs(both[0] - both[1]).max()))
                env.close()
            shared, reference = (1e3 * float(np.mean(seconds[m])) for m in (True, False))
            key = f"threads{threads}/d{delay}_k{execute}"
            rows[key] = {
                "steps": len(seconds[True]),
                "shared_ms": shared,
                "reference_ms": reference,
                "speedup": reference / shared,
                "max_action_diff_first_20_steps": max(diffs),
            }
            print(
                f"{key:18s} shared {shared:6.2f} ms  reference {reference:6.2f} ms  "
                f"x{reference / shared:.2f}  (first 20 actions within {max(diffs):.1e})",
                flush=True,
            )
    result = {
        "benchmark": "agent_step",
        "machine": "2 CPU cores, no GPU",
        "dsdyn": dsdyn.__version__,
        "torch": torch.__version__,
        "work": str(args.work),
        "tasks": args.tasks.split(","),
        "episodes_per_task": args.episodes,
        "results": rows,
    }
    write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
