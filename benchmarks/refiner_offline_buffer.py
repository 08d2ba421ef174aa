"""How long a refiner's offline buffer takes to build: the demonstrations stepped through the frozen
planner (live flow, the planner's chunks, for a refiner on estimates the perception's estimate of
every step), as `train-refiner` does before its first environment step.

    python benchmarks/refiner_offline_buffer.py WORK [--tasks conveyor_pick,rolling_ball,mobile_pour]
        [--max-demos 12] [--rounds 2] [--out benchmarks/results/refiner_offline_buffer.json]

WORK is a benchmarks/planner_recipe.sh folder (WORK/planner_full, WORK/demos). The refiner is the
cpu preset's default (DAgger, d = 4, K = 4, inputs from the planner). Prints and saves the seconds of
each round, rows per second and a checksum of the planned actions (equal across commits that only
make it faster). To compare two commits, run this from each on the same WORK, alternating.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.configs.train_refiner import refiner_config
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.models.refiner import Refiner
from dsdyn.stages import train_refiner

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--tasks", default="conveyor_pick,rolling_ball,mobile_pour")
    parser.add_argument("--max-demos", type=int, default=12, help="demonstrations a task")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "refiner_offline_buffer.json")
    args = parser.parse_args()
    cfg = refiner_config(
        "cpu",
        planner=args.work / "planner_full",
        tasks=tuple(args.tasks.split(",")),
        demos=args.work / "demos",
        out=args.work / "unused",
        delay=4,
        execute=4,
    )
    cfg = replace(cfg, max_demos=args.max_demos)
    policy = PlannerPolicy(*load_planner(cfg.planner), seed=cfg.seed)
    seconds, rows, checksum = [], 0, 0.0
    for _ in range(args.rounds):
        start = time.perf_counter()
        buffer = train_refiner.offline_buffer(cfg, Refiner(cfg.model), policy)
        seconds.append(time.perf_counter() - start)
        rows = int(buffer.size)
        checksum = float(np.abs(buffer.planned[:rows]).sum())
    result = {
        "dsdyn": dsdyn.__version__,
        "torch_threads": torch.get_num_threads(),
        "work": str(args.work),
        "tasks": list(cfg.tasks),
        "max_demos": args.max_demos,
        "inputs": cfg.model.inputs,
        "rows": rows,
        "seconds": seconds,
        "rows_per_s": rows / min(seconds),
        "planned_abs_sum": checksum,
    }
    write_json_atomic(args.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
