"""Cost of one DynBench control step (30 Hz, 17 physics substeps), with and without rendering both
64x64 cameras, against the raw `mj_step` calls it contains, measured in the same run.

    python benchmarks/control_step.py [--steps 300] [--image-size 64]

Saves benchmarks/results/control_step.json.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

import dsdyn
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.artifacts import write_json_atomic


def time_steps(env: DynBenchEnv, steps: int, seed: int = 0) -> float:
    """Median seconds per env.step over an expert episode (restarted when it ends)."""
    env.reset(seed=seed)
    expert = env.expert()
    times = []
    for _ in range(steps):
        action = env.expert_action(expert)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        times.append(time.perf_counter() - start)
        if terminated or truncated:
            seed += 1
            env.reset(seed=seed)
            expert = env.expert()
    return float(np.median(times))


def time_raw_physics(env: DynBenchEnv, steps: int) -> float:
    """Median seconds for the 17 bare mj_step calls of one control step."""
    env.reset(seed=0)
    model, data = env.model, env.sim.data
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        mujoco.mj_step(model, data, nstep=S.N_SUBSTEPS)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "control_step.json")
    args = parser.parse_args()

    rows = {}
    for task in TASKS:
        rendered = DynBenchEnv(task, image_size=args.image_size)
        blind = DynBenchEnv(task, cameras=())
        raw = time_raw_physics(blind, args.steps)
        no_render = time_steps(blind, args.steps)
        with_render = time_steps(rendered, args.steps)
        rendered.close()
        rows[task] = {
            "raw_mj_step_ms": raw * 1e3,
            "step_no_render_ms": no_render * 1e3,
            "step_two_cameras_ms": with_render * 1e3,
            "no_render_over_raw": no_render / raw,
            "render_over_raw": with_render / raw,
        }
        r = rows[task]
        print(
            f"{task:15s} raw {r['raw_mj_step_ms']:.2f} ms  step {r['step_no_render_ms']:.2f} ms  "
            f"step+2 cams {r['step_two_cameras_ms']:.2f} ms  ({r['render_over_raw']:.1f}x raw)",
            flush=True,
        )
    worst = max(r["step_two_cameras_ms"] for r in rows.values())
    print(f"worst step with both {args.image_size}px cameras: {worst:.2f} ms (target < 3 ms)")
    machine = {"machine": platform.machine(), "processor": platform.processor(), "mujoco": mujoco.__version__}
    run = {"image_size": args.image_size, "steps": args.steps, "worst_step_two_cameras_ms": worst}
    result = {"dsdyn": dsdyn.__version__, **machine, **run, "tasks": rows}
    write_json_atomic(args.out, result)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
