"""How precisely must a planner know where the objects are? The state track's planner (which reads
exact object state) evaluated with its object positions perturbed as a perception module's estimate
would be: a fixed offset per body and episode (`object-bias`, the error that does not average out)
or fresh noise every step (`object-noise`), of a given standard deviation in metres. The answer is
the precision an image pathway has to reach before the image planner can succeed; compare it with
what the image encoders reach (benchmarks/results/planner_recipe/perception_encoders.json).

    python experiments/perception_tolerance.py WORK [--planner PLANNER] [--trials 8] [--workers 2]

PLANNER defaults to WORK/planner_full, the latency study's state planner (benchmarks/latency_study.sh
makes it). The planner alone (dsdyn-no-refiner), delay 0, K = 5, every task, the same evaluation
seeds in every cell; cells resume. Writes experiments/results/perception_tolerance.json and .md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dsdyn.configs.evaluate import EvalConfig
from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.reports import wilson
from dsdyn.stages import evaluate

CELLS = (None, "object-bias=0.01", "object-bias=0.02", "object-bias=0.04", "object-noise=0.02")
RESULTS = Path(__file__).parent / "results"


def cell(work: Path, planner: Path, perturb: str | None, trials: int, workers: int) -> list[dict]:
    out = work / "tolerance" / (perturb or "exact").replace("=", "_")
    if not (out / "results.json").exists():
        start = time.perf_counter()
        evaluate.run(
            EvalConfig(
                method="dsdyn-no-refiner",
                planner=planner,
                tasks=tuple(TASKS),
                episodes=trials,
                delays=(0,),
                execute=5,
                perturb=perturb,
                out=out,
                workers=workers,
                resume=out.exists(),
            )
        )
        print(f"{perturb or 'exact'}: {time.perf_counter() - start:.0f} s", flush=True)
    return json.loads((out / "results.json").read_text())["episodes"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("--planner", type=Path)
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    planner = args.planner or args.work / "planner_full"
    rows = {}
    for perturb in CELLS:
        episodes = cell(args.work, planner, perturb, args.trials, args.workers)
        wins = sum(r["success"] for r in episodes)
        rows[perturb or "exact"] = {
            "success": wins / len(episodes),
            "wilson_95": list(wilson(wins, len(episodes))),
            "first_stage": sum(r["milestone"] for r in episodes) / len(episodes),
            "trials": len(episodes),
            "per_task": {
                t: sum(r["success"] for r in episodes if r["task"] == t) / args.trials for t in TASKS
            },
        }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "perception_tolerance.json").write_text(
        json.dumps({"planner": str(planner), "trials_per_task": args.trials, "cells": rows}, indent=2) + "\n"
    )
    lines = [
        "# Success of the state planner when its object positions are off by a perception-like error",
        "",
        f"Planner alone, delay 0, K = 5, {args.trials} trials per task, 9 tasks (same seeds in every row).",
        "",
        "| object positions | success | 95% CI | first stage | " + " | ".join(TASKS) + " |",
        "|---|---|---|---|" + "---|" * len(TASKS),
    ]
    for name, r in rows.items():
        per_task = " | ".join(f"{100 * r['per_task'][t]:.0f}" for t in TASKS)
        low, high = r["wilson_95"]
        lines.append(
            f"| {name} | {100 * r['success']:.0f}% | {100 * low:.0f}-{100 * high:.0f} | "
            f"{100 * r['first_stage']:.0f}% | {per_task} |"
        )
    (RESULTS / "perception_tolerance.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
