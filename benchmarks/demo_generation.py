"""Demonstration throughput: episodes per minute of `generate-demos` for 1 and 2 workers, same run.

    python benchmarks/demo_generation.py [--episodes 10] [--tasks conveyor_pick,rolling_ball]

Saves benchmarks/results/demo_generation.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import dsdyn
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.stages import generate_demos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--tasks", default="conveyor_pick,rolling_ball,conveyor_sort")
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "demo_generation.json"
    )
    args = parser.parse_args()

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            cfg = GenerateDemosConfig(
                out=Path(tmp) / f"w{workers}",
                tasks=tuple(args.tasks.split(",")),
                episodes=args.episodes,
                workers=workers,
            )
            start = time.perf_counter()
            out = generate_demos.run(cfg)
            seconds = time.perf_counter() - start
            manifest = json.loads((out / "manifest.json").read_text())
            n = len(manifest["episodes"])
            steps = sum(e["length"] for e in manifest["episodes"])
            mb = sum(e["bytes"] for e in manifest["episodes"]) / 1e6
            rows[f"workers_{workers}"] = {
                "episodes": n,
                "seconds": seconds,
                "episodes_per_minute": n / seconds * 60,
                "steps_per_second": steps / seconds,
                "mb_per_episode": mb / n,
            }
            print(
                f"workers {workers}: {n} episodes in {seconds:.1f} s = {n / seconds * 60:.1f} episodes/min, "
                f"{steps / seconds:.0f} steps/s, {mb / n:.2f} MB per episode",
                flush=True,
            )
    rows["speedup_2_workers"] = rows["workers_1"]["seconds"] / rows["workers_2"]["seconds"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"dsdyn": dsdyn.__version__, "tasks": args.tasks, **rows}, indent=2) + "\n"
    )
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
