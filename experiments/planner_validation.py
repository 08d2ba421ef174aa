"""Train the cpu-preset Flow-Planner on all nine tasks and report its validation action error per task.

    python experiments/planner_validation.py [--episodes 30] [--steps 3000] [--work data/bench_planner]

Runs generate-demos -> extract-flow -> train-planner (preset cpu) into --work (kept, so it can be
resumed or inspected; finished demos and flow are reused as they are), then saves
experiments/results/planner_validation_VARIANT.json with the wall time of each stage and the final
validation metrics.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import dsdyn
from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.configs.train_planner import planner_config
from dsdyn.dynbench.tasks import TASKS
from dsdyn.stages import extract_flow, generate_demos, train_planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--variant", default="full")
    parser.add_argument("--work", type=Path, default=Path("data/bench_planner"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seconds = {}
    start = time.perf_counter()
    demos, flow = args.work / "demos", args.work / "flow"
    # A finished stage is kept as it is (other planner variants were trained on it).
    if not (demos / "manifest.json").is_file():
        generate_demos.run(
            GenerateDemosConfig(
                out=demos, tasks=tuple(TASKS), episodes=args.episodes, workers=args.workers, resume=True
            )
        )
    seconds["generate_demos"] = time.perf_counter() - start
    start = time.perf_counter()
    if not (flow / "manifest.json").is_file():
        extract_flow.run(ExtractFlowConfig(input=demos, out=flow, workers=args.workers, resume=True))
    seconds["extract_flow"] = time.perf_counter() - start
    start = time.perf_counter()
    out = args.work / f"planner_{args.variant}"
    cfg = planner_config(
        "cpu",
        args.variant,
        head="transformer",
        data=(flow,),
        out=out,
        steps=args.steps,
        cache_dir=args.work / "cache",
        resume=True,
    )
    train_planner.run(cfg)
    seconds["train_planner"] = time.perf_counter() - start
    final = json.loads((out / "manifest.json").read_text())["final"]
    result = {
        "dsdyn": dsdyn.__version__,
        "episodes_per_task": args.episodes,
        "steps": args.steps,
        "variant": args.variant,
        "seconds": seconds,
        "validation": final,
    }
    path = Path(__file__).parent / "results" / f"planner_validation_{args.variant}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(seconds), f"\nsaved {path}")


if __name__ == "__main__":
    main()
