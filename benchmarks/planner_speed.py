"""Flow-Planner speed: training samples/s per preset, and batch-1 inference latency per part on the CPU.

    python benchmarks/planner_speed.py [--steps 20] [--presets debug,cpu] [--heads transformer,estimate]

For the estimate head, both phases are timed (perception at its batch, then planning on the frozen
estimates). Training is measured through the real Trainer (memory-mapped batches, polar images, loss,
AdamW) on a small recorded dataset; inference through PlannerPolicy.infer, the path the runtime uses.
Goals for the cpu preset on 2 cores: a training step at batch 64 in at most 100 ms, a whole chunk in at most
30 ms. Saves benchmarks/results/planner_speed.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.configs.train_planner import planner_config
from dsdyn.io.planner_data import PlannerData, build_cache
from dsdyn.models.policy import PlannerPolicy
from dsdyn.stages import extract_flow, generate_demos
from dsdyn.stages.train_planner import Trainer

RESULTS = Path(__file__).parent / "results"


def timed_steps(trainer: Trainer, first: int, n: int) -> float:
    """Seconds per optimiser step over n steps from step `first` (after 3 of warm-up)."""
    for s in range(3):
        trainer.update_step(first + s)
    start = time.perf_counter()
    for s in range(n):
        trainer.update_step(first + 3 + s)
    return (time.perf_counter() - start) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--presets", default="debug,cpu")
    parser.add_argument("--variants", default="full,no-flow")
    parser.add_argument("--heads", default="transformer,estimate")
    parser.add_argument("--out", type=Path, default=RESULTS / "planner_speed.json")
    args = parser.parse_args()
    rows: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demos = generate_demos.run(
            GenerateDemosConfig(out=tmp / "demos", tasks=("conveyor_pick", "rolling_ball"), episodes=3)
        )
        flow = extract_flow.run(ExtractFlowConfig(input=demos, out=tmp / "flow"))
        combos = [
            (p, h, v)
            for p in args.presets.split(",")
            for h in args.heads.split(",")
            for v in args.variants.split(",")
        ]
        for preset, head, variant in combos:
            cfg = planner_config(
                preset, variant, head=head, data=(flow,), cache_dir=tmp / "cache", out=tmp / "unused"
            )
            data = PlannerData.open(
                build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed),
                aux=cfg.model.aux_dim > 0,
                objects=cfg.model.estimates_objects,
            )
            trainer = Trainer(replace(cfg, val_fraction=0), data, 0, 1)
            extra = {}
            if trainer.perception_steps:  # the estimate head: its perception phase, then planning
                extra["perception_step_ms"] = timed_steps(trainer, 0, args.steps) * 1e3
                extra["perception_batch"] = cfg.perception_batch
                trainer.freeze_perception()
            step_s = timed_steps(trainer, trainer.perception_steps, args.steps)
            policy = PlannerPolicy(trainer.model, trainer.normalizer)
            obs = policy.blank_obs()
            timings = [policy.infer(obs)["timing_ms"] for _ in range(30)]
            latency = {k: float(np.median([t[k] for t in timings])) for k in timings[0]}
            key = f"{preset}/{variant}" if head == "transformer" else f"{preset}/{head}/{variant}"
            rows[key] = {
                **extra,
                "batch_size": cfg.batch_size,
                "train_step_ms": step_s * 1e3,
                "train_samples_per_s": cfg.batch_size / step_s,
                "parameters": sum(p.numel() for p in trainer.model.parameters()),
                "infer_ms": latency,
                "horizon": cfg.model.horizon,
                "euler_steps": cfg.model.flow_steps,
            }
            print(
                f"{key:16s} train step {step_s * 1e3:6.1f} ms at batch {cfg.batch_size} "
                f"({cfg.batch_size / step_s:6.0f} samples/s)   infer {latency['total']:5.1f} ms "
                f"(encoders {latency['rgb_encoder'] + latency['flow_encoder']:.1f}, "
                f"flow image {latency['flow_image']:.1f}, "
                f"prefix {latency['prefix']:.1f}, Euler step {latency['euler_step_mean']:.2f} x "
                f"{cfg.model.flow_steps})",
                flush=True,
            )
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {"dsdyn": dsdyn.__version__, "torch_threads": torch.get_num_threads(), "results": rows}, indent=2
        )
        + "\n"
    )
    print(f"saved {out}")


if __name__ == "__main__":
    main()
