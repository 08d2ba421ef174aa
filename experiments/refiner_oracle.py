"""What a bounded residual could add at best: the planner at a delay with the scripted expert as its
refiner (an oracle that reads the simulator), the residual clipped to a multiple of the refiner's bound.

For each scale s of --scales, every step executes clip(planned + clip(expert - planned, +-s * bound)),
where bound is the refiner's (the cpu preset's, 0.1 of the action range per dimension); s = 0 is the
planner alone, and a large s hands the arm to the expert. Episodes use eval's seeds
(EVAL_SEED_BASE + --seed + i), so s = 0 matches `dsdyn eval --method dsdyn-no-refiner` there.
If the oracle at s = 1 adds little over s = 0, the expert's residual is not a target worth learning
inside the paper's bound; if it adds much, what a learnt refiner misses is the learning.

    python experiments/refiner_oracle.py data/ls2/planner_full --delay 4 --execute 4 \
        --out experiments/results/refiner_oracle/state_d4.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from dsdyn.configs.evaluate import EVAL_SEED_BASE
from dsdyn.configs.train_refiner import REFINER_PRESETS
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.reports import paired_difference, rate
from dsdyn.models.policy import PlannerPolicy
from dsdyn.parallel import parallel_map
from dsdyn.runtime.agent import PlannerAgent
from dsdyn.runtime.closed_loop import planner_alone, play_episode
from dsdyn.runtime.methods import METHODS

BOUND = REFINER_PRESETS["cpu"].model.bound.numpy()


class ExpertResidual:
    """The refiner callable: the expert's action minus the planned one, clipped to `limit`."""

    def __init__(self, env: DynBenchEnv, limit: np.ndarray):
        self.env, self.limit, self.expert = env, limit, None

    def __call__(self, obs: dict, planned: np.ndarray) -> np.ndarray:
        return np.clip(self.env.expert_action(self.expert) - planned, -self.limit, self.limit)


def _work(job: tuple[str, str, float, int, int, list[int]]) -> list[dict]:
    planner, task, scale, delay, execute, seeds = job
    import torch

    torch.set_num_threads(1)
    policy = PlannerPolicy(*load_planner(Path(planner)))
    env = DynBenchEnv(task, image_size=policy.cfg.image_size, cameras=policy.cfg.cameras)
    oracle = ExpertResidual(env, scale * BOUND) if scale > 0 else None
    method = METHODS[planner_alone(policy.cfg.variant)]
    agent = PlannerAgent(method, policy, delay, execute, refiner=oracle)
    rows = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        if oracle is not None:
            oracle.expert = env.expert()
        agent.reset(seed)
        ok, reached = play_episode(env, obs, info, lambda o: agent.act(env.steps, o, env.gripper_cmd))
        rows.append(
            {"task": task, "seed": seed, "delay": delay, "scale": scale, "success": ok, "milestone": reached}
        )
    env.close()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("planner", type=Path)
    p.add_argument("--tasks", default="all")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0, help="eval's --seed: episodes EVAL_SEED_BASE + seed + i")
    p.add_argument("--delay", type=int, default=4)
    p.add_argument("--execute", type=int, default=4)
    p.add_argument(
        "--scales", default="0,1,2,4,100", help="multiples of the refiner's bound (0: planner alone)"
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("experiments/results/refiner_oracle/oracle.json"))
    args = p.parse_args()
    tasks = resolve_tasks(args.tasks)
    scales = [float(s) for s in args.scales.split(",")]
    seeds = [EVAL_SEED_BASE + args.seed + i for i in range(args.episodes)]
    jobs = [(str(args.planner), t, s, args.delay, args.execute, seeds) for s in scales for t in tasks]
    start = time.perf_counter()
    rows = [r for chunk in parallel_map(_work, jobs, args.workers) for r in chunk]
    alone = [r for r in rows if r["scale"] == 0]
    summary = {}
    for s in scales:
        mine = [r for r in rows if r["scale"] == s]
        entry = {**rate(mine), "per_task": {t: rate(mine, task=t)["success"] for t in tasks}}
        if alone and s != 0:
            entry["paired_vs_planner_alone"] = paired_difference(mine, alone)
        summary[str(s)] = entry
        line = f"scale {s:g}: {100 * entry['success']:.1f}% (first stage {100 * entry['first_stage']:.0f}%)"
        if "paired_vs_planner_alone" in entry:
            d = entry["paired_vs_planner_alone"]
            line += (
                f", {100 * d['mean']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] vs alone"
            )
        print(line, {t: round(100 * v) for t, v in entry["per_task"].items()})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "planner": str(args.planner),
        "delay": args.delay,
        "execute": args.execute,
        "episodes_per_task": args.episodes,
        "seed": args.seed,
        "bound": BOUND.tolist(),
        "wall_s": time.perf_counter() - start,
        "scales": summary,
        "episodes": rows,
    }
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
