"""Scripted-expert success rate per DynBench task over many seeds (no rendering).

    python benchmarks/expert_success.py [--episodes 100] [--tasks all] [--seed 0] [--speed-scale 1]
        [--robot panda|menagerie]

Prints a table and saves benchmarks/results/expert_success_<version>.json, the DynBench version of the
tasks (`--tasks all-v0`: v0's); `_speed<S>` follows with a speed scale other than 1 (every object
speed times S, the latency study's difficulty axis), `_menagerie` on the Menagerie Panda, which needs
MENAGERIE_ROOT or mujoco-menagerie.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import dsdyn
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import make_task, resolve_tasks


def run_expert(env: DynBenchEnv, seed: int) -> tuple[bool, int]:
    """One expert episode without cameras; returns (success, steps)."""
    env.reset(seed=seed)
    expert = env.expert()
    while True:
        _, _, terminated, truncated, _ = env.step(env.expert_action(expert))
        if terminated or truncated:
            return terminated, env.steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed-scale", type=float, default=1.0)
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    versions = sorted({make_task(t).version for t in tasks})
    suffix = "_" + "_".join(versions)
    suffix += "" if args.speed_scale == 1.0 else f"_speed{args.speed_scale:g}"
    suffix += "" if args.robot == "panda" else f"_{args.robot}"
    args.out = args.out or Path(__file__).parent / "results" / f"expert_success{suffix}.json"

    rows = {}
    for task in tasks:
        env = DynBenchEnv(task, cameras=(), speed_scale=args.speed_scale, robot=args.robot)
        start = time.perf_counter()
        results = [run_expert(env, args.seed + i) for i in range(args.episodes)]
        seconds = time.perf_counter() - start
        failures = [args.seed + i for i, (ok, _) in enumerate(results) if not ok]
        rows[task] = {
            "episodes": args.episodes,
            "success_rate": 1 - len(failures) / args.episodes,
            "mean_steps": sum(n for _, n in results) / args.episodes,
            "failed_seeds": failures,
            "seconds": round(seconds, 2),
        }
        print(
            f"{task:15s} success {rows[task]['success_rate']:6.1%}  "
            f"mean steps {rows[task]['mean_steps']:6.1f}"
            f"  failed seeds {failures[:10]}",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "dsdyn": dsdyn.__version__,
                "dynbench": versions,
                "robot": args.robot,
                "seed": args.seed,
                "speed_scale": args.speed_scale,
                "tasks": rows,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
