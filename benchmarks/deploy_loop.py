"""Real-time deploy runs: the fast loop's rate, jitter and deadline misses with the planner in-process
and behind the websocket server (a separate process on the same machine).

    python benchmarks/deploy_loop.py --planner CKPT [--refiner CKPT] [--task T] [--duration 10]

Runs `dsdyn deploy run` logic for `--duration` seconds each way (continuing past success) on an
otherwise idle machine and saves benchmarks/results/deploy_loop.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from dsdyn.configs.deploy import DeployConfig
from dsdyn.stages import deploy

RESULTS = Path(__file__).parent / "results"
KEYS = (
    "steps", "loop_hz", "jitter_ms_std", "jitter_ms_p99", "work_ms_median", "work_ms_p99",
    "refiner_ms_median", "missed_deadlines", "planner_latency_ms_median", "planner_latency_ms_p90",
    "server_infer_ms_median", "chunks", "underruns", "startup_holds", "stale_actions_dropped",
    "late_sim_steps", "delay_steps_final",
)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--planner", required=True)
    parser.add_argument("--refiner", default=None)
    parser.add_argument("--task", default="dynamic_drop")
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    base = DeployConfig(
        task=args.task,
        seed=1_000_000,
        planner=args.planner,
        refiner=Path(args.refiner) if args.refiner else None,
        duration_s=args.duration,
        stop_on_done=False,
        method="dsdyn" if args.refiner else "dsdyn-no-refiner",
    )
    rows = {"local": deploy.run(base)}
    server = subprocess.Popen(
        [sys.executable, "-m", "dsdyn", "deploy", "serve-planner", "--planner", args.planner, "--port", "0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = json.loads(server.stdout.readline())["serving"]
        rows["remote"] = deploy.run(DeployConfig(**{**base.__dict__, "planner": url}))
    finally:
        server.terminate()
        server.wait(10)
    result = {
        "benchmark": "deploy_loop",
        "machine": "2 CPU cores, no GPU",
        "task": args.task,
        "duration_s": args.duration,
        "planner": args.planner,
        "refiner": args.refiner,
        "runs": {k: {key: v.get(key) for key in KEYS} for k, v in rows.items()},
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "deploy_loop.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["runs"], indent=1))


if __name__ == "__main__":
    main()
