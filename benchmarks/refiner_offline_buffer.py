"""How long a refiner's offline buffer takes to build: the demonstrations stepped through the frozen
planner (live flow, the planner's chunks, for a refiner on estimates the perception's estimate of
every step), as `train-refiner` does before its first environment step.

    python benchmarks/refiner_offline_buffer.py WORK [--tasks conveyor_pick,rolling_ball,mobile_pour]
        [--max-demos 12] [--rounds 2] [--planner WORK/planner_full] [--compare-estimates]
        [--out benchmarks/results/refiner_offline_buffer.json, with --compare-estimates
        refiner_offline_buffer_estimates.json]

WORK is a benchmarks/planner_recipe.sh folder (WORK/planner_full, WORK/demos). The refiner is the
cpu preset's default (DAgger, d = 4, K = 4, inputs from the planner). Prints and saves the seconds of
each round, rows per second and a checksum of the planned actions (equal across commits that only
make it faster). To compare two commits, run this from each on the same WORK, alternating.

With --compare-estimates (a planner that kept its estimate pass, `estimates.npz`), each round builds
the buffer twice, reading the estimates live and then from the planner's file, and the result adds
the ratio of their times and the largest differences between the two buffers' rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.configs.train_refiner import refiner_config
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.models.refiner import Refiner
from dsdyn.stages import train_refiner

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--tasks", default="conveyor_pick,rolling_ball,mobile_pour", help="names, or all")
    parser.add_argument("--max-demos", type=int, default=12, help="demonstrations a task")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--planner", type=Path, default=None, help="default: WORK/planner_full")
    parser.add_argument("--compare-estimates", action="store_true")
    parser.add_argument(
        "--out", type=Path, help="default: refiner_offline_buffer(_estimates with --compare-estimates).json"
    )
    args = parser.parse_args()
    cfg = refiner_config(
        "cpu",
        planner=args.planner or args.work / "planner_full",
        tasks=tuple(resolve_tasks(args.tasks)),
        demos=args.work / "demos",
        out=args.work / "unused",
        delay=4,
        execute=4,
    )
    cfg = replace(cfg, max_demos=args.max_demos)
    policy = PlannerPolicy(*load_planner(cfg.planner), seed=cfg.seed)
    ways = {"live": None}
    if args.compare_estimates:
        saved = train_refiner.planner_estimates(cfg, policy)
        if saved is None:
            raise SystemExit(
                f"{cfg.planner} kept no estimates.npz; train it with this commit's train-planner"
            )
        ways["planner_estimates"] = saved
    seconds: dict[str, list[float]] = {way: [] for way in ways}
    buffers = {}
    for _ in range(args.rounds):
        for way, estimates in ways.items():
            start = time.perf_counter()
            buffers[way] = train_refiner.offline_buffer(cfg, Refiner(cfg.model), policy, estimates)
            seconds[way].append(time.perf_counter() - start)
    live = buffers["live"]
    rows = int(live.size)
    result = {
        "command": "python " + " ".join(sys.argv),
        "machine": "2 CPU cores, no GPU, alone on the cores",
        "dsdyn": dsdyn.__version__,
        "torch_threads": torch.get_num_threads(),
        "work": str(args.work),
        "planner": str(cfg.planner),
        "tasks": list(cfg.tasks),
        "max_demos": args.max_demos,
        "inputs": cfg.model.inputs,
        "rows": rows,
        "seconds": seconds["live"],
        "rows_per_s": rows / min(seconds["live"]),
        "planned_abs_sum": float(np.abs(live.planned[:rows]).sum()),
    }
    if args.compare_estimates:
        other = buffers["planner_estimates"]
        largest = {
            k: float(np.abs(getattr(other, k)[:rows] - getattr(live, k)[:rows]).max())
            for k in ("state", "planned", "u")
        }
        result["planner_estimates"] = {
            "seconds": seconds["planner_estimates"],
            "speedup": min(seconds["live"]) / min(seconds["planner_estimates"]),
            "rows": int(other.size),
            "largest_difference": largest,
            "mean_abs_difference_u": float(np.abs(other.u[:rows] - live.u[:rows]).mean()),
            "mean_abs_u": float(np.abs(live.u[:rows]).mean()),
            "planned_abs_sum": float(np.abs(other.planned[:rows]).sum()),
        }
    name = "refiner_offline_buffer" + ("_estimates" if args.compare_estimates else "")
    write_json_atomic(args.out or RESULTS / f"{name}.json", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
