"""Res-Refiner speed on the CPU: one RLPD update at batch 256, and one refiner step at batch 1.

    python benchmarks/refiner_speed.py [--iters 20] [--presets debug,cpu]

The update is the real `Learner.update` (DrQ shift, a critic step with the target critic's soft
value, an actor and a temperature step) on random transitions; the step is `RefinerPolicy.residual`,
what the runtime calls every control step (image resizing included). Goals for the cpu preset on 2
cores: an update in at most 150 ms, a step in at most 3 ms. Saves benchmarks/results/refiner_speed.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.configs.train_refiner import REFINER_PRESETS
from dsdyn.models.policy import RefinerPolicy
from dsdyn.models.refiner import Refiner
from dsdyn.models.rlpd import Batch, Learner, random_shift

RESULTS = Path(__file__).parent / "results"


def batch(cfg, n: int, gen: torch.Generator) -> Batch:
    s, c = cfg.image_size, len(cfg.cameras)
    images = torch.randint(0, 256, (n, c, s, s, 3), generator=gen, dtype=torch.uint8)
    nxt = torch.randint(0, 256, (n, c, s, s, 3), generator=gen, dtype=torch.uint8)
    return Batch(
        images=random_shift(images, 4, gen),
        state=torch.randn(n, cfg.state_dim, generator=gen),
        planned=torch.randn(n, 8, generator=gen) * 0.03,
        u=torch.rand(n, 8, generator=gen) * 2 - 1,
        reward=(torch.rand(n, generator=gen) < 0.05).float(),
        done=(torch.rand(n, generator=gen) < 0.05).float(),
        next_images=random_shift(nxt, 4, gen),
        next_state=torch.randn(n, cfg.state_dim, generator=gen),
        next_planned=torch.randn(n, 8, generator=gen) * 0.03,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--presets", default="debug,cpu")
    args = parser.parse_args()
    rows = {}
    for preset in args.presets.split(","):
        run = REFINER_PRESETS[preset]
        cfg = run.model
        torch.set_num_threads(2)
        model = Refiner(cfg)
        learner = Learner(model, run.rlpd, torch.device("cpu"))
        gen = torch.Generator().manual_seed(0)
        times = []
        for i in range(args.iters + 3):
            b = batch(cfg, run.batch_size, gen)  # batch assembly is not part of the update's time
            start = time.perf_counter()
            learner.update([b], gen)
            if i >= 3:
                times.append(time.perf_counter() - start)
        torch.set_num_threads(1)  # what the runtime uses for batch-1 work
        policy = RefinerPolicy(model)
        obs = {c: np.random.default_rng(0).integers(0, 256, (64, 64, 3), np.uint8) for c in cfg.cameras}
        obs.update(qpos=np.zeros(7, np.float32), qtarget=np.zeros(7, np.float32))
        obs.update(gripper=np.ones(1, np.float32), gripper_cmd=np.ones(1, np.float32))
        planned = np.zeros(8, np.float32)
        for _ in range(20):
            policy.residual(obs, planned)
        steps = []
        for _ in range(200):
            start = time.perf_counter()
            policy.residual(obs, planned)
            steps.append(time.perf_counter() - start)
        rows[preset] = {
            "batch_size": run.batch_size,
            "update_ms_median": 1e3 * float(np.median(times)),
            "update_ms_p90": 1e3 * float(np.percentile(times, 90)),
            "step_ms_median": 1e3 * float(np.median(steps)),
            "step_ms_p99": 1e3 * float(np.percentile(steps, 99)),
            "parameters": sum(p.numel() for p in model.parameters()),
        }
        print(preset, json.dumps(rows[preset]))
    RESULTS.mkdir(exist_ok=True)
    result = {
        "benchmark": "refiner_speed",
        "machine": "2 CPU cores, no GPU",
        "torch": torch.__version__,
        "dsdyn": dsdyn.__version__,
        "goals_cpu": {"update_ms": 150, "step_ms": 3},
        "presets": rows,
    }
    (RESULTS / "refiner_speed.json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
