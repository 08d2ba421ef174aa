"""Did a runtime change alter what eval measures? Re-run latency-study cells at one delay with the
current code and compare every episode (success, steps, chunks, holds) with the rows the study wrote.

    python experiments/eval_unchanged.py WORK [--delay 3]

WORK is the latency study's work folder (benchmarks/latency_study.sh WORK); the cells compared are
rtc (the base planner, RTC guidance), dsdyn (the full planner, roll-forward and the RL refiner) and
pi05 (sync), 8 seeds x 9 tasks each. Writes experiments/results/eval_unchanged.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dsdyn.configs.evaluate import EvalConfig
from dsdyn.dynbench.tasks import TASKS
from dsdyn.stages import evaluate

CELLS = (
    ("rtc_Kauto_x1", "rtc", "planner_base", None),
    ("dsdyn_Kauto_x1", "dsdyn-rl", "planner_full", "refiner_rl"),
    ("pi05_Kauto_x1", "pi05", "planner_base", None),
)


def rows(episodes: list[dict], delay: int) -> dict[tuple, tuple]:
    return {
        (r["task"], r["seed"]): (r["success"], r["steps"], r["chunks"], r["holds"])
        for r in episodes
        if r["delay"] == delay
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("--delay", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    report = {"delay": args.delay}
    for name, method, planner, refiner in CELLS:
        old = rows(
            json.loads((args.work / "eval" / name / "results.json").read_text())["episodes"], args.delay
        )
        cfg = EvalConfig(
            method=method,
            planner=args.work / planner,
            refiner=args.work / refiner if refiner else None,
            tasks=tuple(TASKS),
            episodes=8,
            delays=(args.delay,),
            execute=0,
            out=args.work / "eval_unchanged" / name,
            workers=args.workers,
            overwrite=True,
        )
        new = rows(json.loads((evaluate.run(cfg) / "results.json").read_text())["episodes"], args.delay)
        report[name] = {
            "episodes": len(new),
            "identical": sum(old.get(k) == v for k, v in new.items()),
            "successes_before": sum(v[0] for v in old.values()),
            "successes_now": sum(v[0] for v in new.values()),
        }
        print(name, report[name], flush=True)
    out = Path(__file__).parent / "results" / "eval_unchanged.json"
    out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
