"""How much eval gains from stepping the episodes of a task and delay side by side (`--lockstep`, the
planner's perception read in one batch a step) against one episode at a time (`--lockstep 1`, the
reference), on the same planner, refiner and seeds, each process on one thread.

    python benchmarks/eval_lockstep.py [--planner artifacts/quickstart/planner]
        [--refiner artifacts/quickstart/refiner] [--tasks conveyor_pick,dynamic_drop] [--episodes 10]
        [--delays 4] [--execute 4] [--lockstep 10] [--methods dsdyn,dsdyn-no-refiner] [--workers 1]
        [--out benchmarks/results/eval_lockstep.json]

The defaults are `make quickstart`'s planner and refiner (the default preset's perception, trained
briefly: the time a step costs does not depend on how well it was trained). For each method, both
settings run in turn (the reference first), in `--workers` processes (the table runs 2); prints and
saves the milliseconds a control step costs (episode seconds over control steps), their ratio, each
whole eval's seconds, and how many episodes have the same outcome (batched estimates differ from one
frame's by float rounding, so a few outcomes may differ).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

import dsdyn
from dsdyn.configs.evaluate import EvalConfig
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.stages import evaluate

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--planner", type=Path, default=Path("artifacts/quickstart/planner"))
    parser.add_argument("--refiner", type=Path, default=Path("artifacts/quickstart/refiner"))
    parser.add_argument("--tasks", default="conveyor_pick,dynamic_drop")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--delays", default="4")
    parser.add_argument("--execute", type=int, default=4)
    parser.add_argument("--lockstep", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--methods", default="dsdyn,dsdyn-no-refiner")
    parser.add_argument("--out", type=Path, default=RESULTS / "eval_lockstep.json")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as an eval worker runs
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods.split(","):
            cfg = EvalConfig(
                method=method,
                planner=args.planner,
                refiner=args.refiner if method == "dsdyn" else None,
                tasks=tuple(args.tasks.split(",")),
                episodes=args.episodes,
                delays=tuple(int(d) for d in args.delays.split(",")),
                execute=args.execute,
                workers=args.workers,
            )
            episodes, wall = {}, {}
            for lockstep in (1, args.lockstep):
                out = Path(tmp) / f"{method}_{lockstep}"
                start = time.perf_counter()
                evaluate.run(replace(cfg, lockstep=lockstep, out=out))
                wall[lockstep] = round(time.perf_counter() - start, 1)
                episodes[lockstep] = json.loads((out / "results.json").read_text())["episodes"]
            ms = {
                k: 1e3 * sum(r["seconds"] for r in eps) / sum(r["steps"] for r in eps)
                for k, eps in episodes.items()
            }
            one, together = episodes[1], episodes[args.lockstep]
            row = {
                "method": method,
                "episodes": len(one),
                "ms_per_step_one_at_a_time": round(ms[1], 2),
                f"ms_per_step_lockstep_{args.lockstep}": round(ms[args.lockstep], 2),
                "speedup": round(ms[1] / ms[args.lockstep], 2),
                "eval_seconds": [wall[1], wall[args.lockstep]],
                "successes": [sum(r["success"] for r in one), sum(r["success"] for r in together)],
                "same_outcome": sum(a["success"] == b["success"] for a, b in zip(one, together)),
            }
            print(json.dumps(row))
            rows.append(row)
    result = {
        "dsdyn": dsdyn.__version__,
        "planner": str(args.planner),
        "tasks": args.tasks,
        "delays": args.delays,
        "execute": args.execute,
        "workers": args.workers,
        "threads": 1,
        "rows": rows,
    }
    history = json.loads(args.out.read_text()) if args.out.is_file() else []
    write_json_atomic(args.out, [*history, result])


if __name__ == "__main__":
    main()
