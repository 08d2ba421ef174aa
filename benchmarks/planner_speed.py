"""Flow-Planner speed: training samples/s per preset, and batch-1 inference latency per part on the CPU.

    python benchmarks/planner_speed.py [--steps 20] [--presets debug,cpu] [--heads transformer,estimate]
        [--degrade 0,0.5] [--degrade-cover 0,0.5] [--memory-format channels_last,contiguous]
        [--encoders eager,compiled]

For the estimate head, both phases are timed (perception at its batch, then planning on the frozen
estimates), and the perception step part by part (drawing, reading, augmenting, each module's forward
and backward, clipping, the optimiser) with the estimate pass that ends it (reading against the
model, at the perception's batch size and at 256), and the step's CPU time by kind of operation
(convolutions, their backward, GELU, GroupNorm, the rest). With --degrade, each setting of
train-planner --degrade (and of --degrade-cover, with a --degrade above 0) is timed in turn (its cost
is in the perception step's "augment" part); with
--memory-format contiguous the encoders train in the default memory layout instead of the trainer's
channels-last one, with --encoders compiled through torch.compile (same-run references). Training is measured
through the real Trainer (memory-mapped batches, polar images, loss, AdamW) on a small recorded
dataset; inference through PlannerPolicy.infer, the path the runtime uses.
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
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.models.planner.encoders import SpatialSoftmax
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


class ModuleClock:
    """Forward wall time of named modules, from hooks, and the inputs of their last call (to time
    each one's backward alone: `backward_ms`)."""

    def __init__(self, modules: dict[str, torch.nn.Module]):
        self.modules = modules
        self.ms = dict.fromkeys(modules, 0.0)
        self.inputs: dict[str, tuple] = {}
        self._start: dict[str, float] = {}
        self._handles = []
        for name, module in modules.items():
            self._handles += [
                module.register_forward_pre_hook(lambda _, args, n=name: self._tick(n, args)),
                module.register_forward_hook(lambda *_, n=name: self._tock(n)),
            ]

    def _tick(self, name: str, args: tuple) -> None:
        self.inputs[name] = tuple(a.detach() if torch.is_tensor(a) else a for a in args)
        self._start[name] = time.perf_counter()

    def _tock(self, name: str) -> None:
        self.ms[name] += (time.perf_counter() - self._start.pop(name)) * 1e3

    def remove(self) -> None:
        for h in self._handles:
            h.remove()

    def backward_ms(self, n: int) -> dict[str, float]:
        """Each module's backward alone (ms, mean of n) on its last inputs, a gradient of ones on its
        output: a forward and backward timed, the forward alone subtracted."""
        out = {}
        for name, module in self.modules.items():
            if name not in self.inputs:
                continue
            args = self.inputs[name]
            both = fwd = 0.0
            for _ in range(n):
                t0 = time.perf_counter()
                with torch.no_grad():
                    module(*args)
                t1 = time.perf_counter()
                y = module(*args)
                y = y[0] if isinstance(y, tuple) else y
                y.backward(torch.ones_like(y))
                t2 = time.perf_counter()
                fwd, both = fwd + t1 - t0, both + t2 - t1
            module.zero_grad(set_to_none=True)
            out[name] = max(0.0, both - fwd) / n * 1e3
        return out


def perception_parts(trainer: Trainer, n: int) -> dict[str, float]:
    """One perception step part by part (ms, mean over n steps after 3 of warm-up): drawing the rows,
    reading the batch, augmenting it, the loss's forward (each perception module's share) and
    backward (each module's alone, on its inputs of the last step), gradient clipping and the
    optimiser; their sum beside a whole step."""
    model = trainer.model
    modules = {}
    for name in ("rgb_encoders", "motion_encoders", "velocity_estimator", "estimator", "selector"):
        group = getattr(model, name, None)
        if isinstance(group, torch.nn.ModuleList):
            modules.update({f"{name}.{i}": m for i, m in enumerate(group)})
        elif group is not None:
            modules[name] = group
    parts = dict.fromkeys(("draw", "read", "augment", "forward", "backward", "clip", "optimizer"), 0.0)
    clock = None
    for s in range(n + 3):
        if s == 3:
            clock, parts = ModuleClock(modules), dict.fromkeys(parts, 0.0)
        t0 = time.perf_counter()
        rows, shift, gen = trainer.draw(s)
        t1 = time.perf_counter()
        trainer.batch(rows, shift)  # the reads alone: what augmenting costs is the difference
        t2 = time.perf_counter()
        batch = trainer.batch(rows, shift, augment=gen)
        t3 = time.perf_counter()
        trainer.model.train()
        loss = trainer.loss(batch, gen, True)
        t4 = time.perf_counter()
        trainer.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t5 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        t6 = time.perf_counter()
        trainer.optimizer.step()
        t7 = time.perf_counter()
        for key, dt in zip(
            parts, (t1 - t0, t2 - t1, (t3 - t2) - (t2 - t1), t4 - t3, t5 - t4, t6 - t5, t7 - t6)
        ):
            parts[key] += dt * 1e3
    clock.remove()
    out = {k: v / n for k, v in parts.items()}
    out["sum_ms"] = sum(out.values()) - out["read"]  # a step reads once: the augmented batch
    out["modules_forward"] = {k: v / n for k, v in clock.ms.items()}
    out["modules_backward_alone"] = clock.backward_ms(n)
    return out


OP_FAMILIES = {  # aten ops of a perception step, by what they belong to
    "convolution_backward": ("convolution_backward",),
    "convolution": ("mkldnn_convolution", "convolution", "_convolution"),
    "gelu": ("gelu", "gelu_backward"),
    "group_norm": ("native_group_norm", "native_group_norm_backward", "group_norm"),
}


def perception_ops(trainer: Trainer, first: int, n: int) -> dict[str, float]:
    """The share of a perception step's CPU time (torch.profiler, self time of each aten op over n
    steps from step `first`) in convolutions, their backward, GELU (both passes), GroupNorm (both
    passes) and everything else."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for s in range(first, first + n):
            trainer.update_step(s)
    self_us = {e.key.removeprefix("aten::"): e.self_cpu_time_total for e in prof.key_averages()}
    total = sum(self_us.values())
    shares = {family: sum(self_us.get(op, 0.0) for op in ops) / total for family, ops in OP_FAMILIES.items()}
    shares["other"] = 1.0 - sum(shares.values())
    return shares


def estimate_pass(trainer: Trainer, step: int | None = None) -> dict[str, float]:
    """The pass that ends perception (every frame's estimate at the perception's batch size, no
    autograd, as `Trainer.estimate_rows` runs it): frames per second, and the share of reading the
    batches against running the encoders and estimator. Timed on a second pass over the frames (the
    first sets up oneDNN's kernels for each batch size)."""
    rows = np.arange(len(trainer.data.state))
    model, step = trainer.model, step or trainer.cfg.perception_batch
    model.eval()
    with torch.no_grad():
        for _ in range(2):
            read = run = 0.0
            for i in range(0, len(rows), step):
                t0 = time.perf_counter()
                b = trainer.batch(rows[i : i + step], np.zeros(len(rows[i : i + step]), int))
                t1 = time.perf_counter()
                features = model.encode_images(b.rgb, b.motion)
                model.estimate(features, b.objects[:, :PROPRIO_DIM])
                t2 = time.perf_counter()
                read, run = read + t1 - t0, run + t2 - t1
    model.train()
    return {
        "frames": len(rows),
        "frames_per_s": len(rows) / (read + run),
        "read_ms_per_frame": read / len(rows) * 1e3,
        "model_ms_per_frame": run / len(rows) * 1e3,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--presets", default="debug,cpu")
    parser.add_argument("--variants", default="full,no-flow")
    parser.add_argument("--heads", default="transformer,estimate")
    parser.add_argument("--degrade", default="0", help="train-planner --degrade settings, comma-separated")
    parser.add_argument(
        "--degrade-cover", default="0", help="train-planner --degrade-cover settings, comma-separated"
    )
    parser.add_argument(
        "--memory-format",
        default="channels_last",
        help="the estimate head's encoder layout in training, comma-separated: channels_last (the "
        "trainer's) and/or contiguous (the default layout, for a same-run reference)",
    )
    parser.add_argument(
        "--encoders",
        default="eager",
        help="the estimate head's encoders in training, comma-separated: eager (the trainer's) and/or "
        "compiled (torch.compile on each, measured after its compilation)",
    )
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
            (p, h, v, float(g), float(c), m, e)
            for p in args.presets.split(",")
            for h in args.heads.split(",")
            for v in args.variants.split(",")
            for g in args.degrade.split(",")
            for c in args.degrade_cover.split(",")
            for m in args.memory_format.split(",")
            for e in args.encoders.split(",")
            if float(g) or not float(c)  # cover is a share of the degraded samples
        ]
        for preset, head, variant, degrade, cover, memory, encoders in combos:
            cfg = planner_config(
                preset,
                variant,
                head=head,
                data=(flow,),
                cache_dir=tmp / "cache",
                out=tmp / "unused",
                degrade=degrade,
                degrade_cover=cover,
            )
            data = PlannerData.open(
                build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed),
                aux=cfg.model.aux_dim > 0,
                objects=cfg.model.estimates_objects,
            )
            trainer = Trainer(replace(cfg, val_fraction=0), data, 0, 1)
            if memory == "contiguous":  # in place: the optimiser keeps the same parameters
                trainer.model.to(memory_format=torch.contiguous_format)
            elif memory != "channels_last":
                parser.error(f"--memory-format takes channels_last or contiguous, not {memory}")
            if encoders == "compiled":
                for module in trainer.model.modules():
                    if isinstance(module, SpatialSoftmax):
                        module.compile()
            elif encoders != "eager":
                parser.error(f"--encoders takes eager or compiled, not {encoders}")
            extra = {}
            if trainer.perception_steps:  # the estimate head: its perception phase, then planning
                timed_steps(trainer, 0, 3)  # the compiled encoders compile here
                extra["perception_step_ms"] = timed_steps(trainer, 3, args.steps) * 1e3
                extra["perception_batch"] = cfg.perception_batch
                extra["perception_parts_ms"] = perception_parts(trainer, args.steps)
                extra["perception_op_shares"] = perception_ops(trainer, args.steps + 6, 5)
                extra["estimate_pass"] = estimate_pass(trainer)
                extra["estimate_pass_at_256"] = estimate_pass(trainer, 256)
                print(f"{preset}/{head}/{variant} perception: {json.dumps(extra, indent=1)}", flush=True)
                trainer.freeze_perception()
            step_s = timed_steps(trainer, trainer.perception_steps, args.steps)
            policy = PlannerPolicy(trainer.model, trainer.normalizer)
            obs = policy.blank_obs()
            timings = [policy.infer(obs)["timing_ms"] for _ in range(30)]
            latency = {k: float(np.median([t[k] for t in timings])) for k in timings[0]}
            key = f"{preset}/{variant}" if head == "transformer" else f"{preset}/{head}/{variant}"
            key += f"/degrade{degrade:g}" if degrade else ""
            key += f"/cover{cover:g}" if cover else ""
            key += "/contiguous" if memory == "contiguous" else ""
            key += "/compiled" if encoders == "compiled" else ""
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
