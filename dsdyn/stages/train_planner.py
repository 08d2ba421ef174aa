"""train-planner: fit a Flow-Planner to demonstrations (with optical flow), on one or many processes.

Under `torchrun --nproc-per-node N -m dsdyn train-planner ...` each process draws its share of every
batch and DistributedDataParallel averages gradients (gloo on CPU, nccl on GPU); process 0 writes.
Every random draw of step s comes from a generator seeded by (seed, s, rank), so a resumed run
continues exactly where an uninterrupted one would be.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dsdyn.configs.evaluate import EVAL_SEED_BASE
from dsdyn.configs.train_planner import LEGACY, RUN_OPTIONS, TrainPlannerConfig
from dsdyn.dynbench.tasks import make_task
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    MANIFEST,
    begin_output,
    config_dict,
    sha256_file,
    write_manifest,
)
from dsdyn.io.checkpoints import (
    FILES,
    load_planner,
    load_resume,
    planner_record,
    save_planner,
    save_resume,
)
from dsdyn.io.episodes import load_dataset_manifest
from dsdyn.io.estimates import ESTIMATES
from dsdyn.io.flow_episodes import load_flow_manifest
from dsdyn.io.planner_data import MOTION, PlannerData, build_cache, cache_columns, shift_indices
from dsdyn.io.plots import pyplot, read_log, save_figure
from dsdyn.models.exposure import measure_exposure
from dsdyn.models.locate import fit_geometry
from dsdyn.models.normalizer import Normalizer
from dsdyn.models.planner import VARIANTS, FlowMatching, PlannerConfig, build_planner
from dsdyn.models.planner.encoders import channels_last
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.closed_loop import closed_loop
from dsdyn.stages.common import print_table, truncate_log
from dsdyn.stages.planner_batches import Batch, BatchSource
from dsdyn.stages.planner_perception import PerceptionPhase

log = logging.getLogger(__name__)


class Trainer(BatchSource, PerceptionPhase):
    """The data, model and optimiser of one training run; `run` below drives it."""

    def __init__(self, cfg: TrainPlannerConfig, data: PlannerData, rank: int, world: int):
        self.cfg, self.data, self.rank, self.world = cfg, data, rank, world
        self.mcfg: PlannerConfig = cfg.model
        self.degrade_range = replace(
            self.degrade_range, occlude=cfg.degrade_occlude, cover=cfg.degrade_cover, drop=cfg.degrade_drop
        )
        self.device = torch.device(cfg.device if world == 1 or cfg.device == "cpu" else f"cuda:{rank}")
        self.train_eps, self.val_eps = data.split(cfg.val_fraction, cfg.seed)
        if len(self.train_eps) == 0:
            raise DsdynError("no training episodes left after the validation split; record more demos")
        self.train_rows = data.frames_of(self.train_eps)
        self.val_rows = data.frames_of(self.val_eps)
        self.starts = np.array([e["start"] for e in data.episodes])
        self.lengths = np.array([e["length"] for e in data.episodes])
        self.text_ids, self.text_mask = data.text(self.mcfg.vocab_size, self.mcfg.max_text)
        train = np.sort(self.train_rows)
        objects = data.objects[train] if data.objects is not None else None
        self.normalizer = Normalizer.fit(data.state[train], data.action[train], objects)
        if data.rgb is not None:  # the light its images had, for eval --auto-exposure
            self.normalizer.exposure = measure_exposure(data.rgb, data.cameras)
        # The estimate head first learns to see (perception), then plans from frozen estimates.
        # Perception taken from another run (`perception_from`) is frozen from the first step.
        trains_perception = self.mcfg.estimates_objects and cfg.perception_from is None
        self.perception_steps = cfg.perception_steps if trains_perception else 0
        self.total_steps = self.perception_steps + cfg.steps
        self.estimates: np.ndarray | None = None  # (N, object_dim - PROPRIO_DIM) normalised
        self.estimate_noise: np.ndarray | None = None
        self.perception_report: dict[str, Any] = {}
        if self.mcfg.aux_dim:
            if data.aux is None or data.aux.shape[1] != self.mcfg.aux_dim:
                raise DsdynError(f"the planner's auxiliary head needs {self.mcfg.aux_dim} targets per frame")
            train_aux = data.aux[np.sort(self.train_rows)]
            self.aux_mean, self.aux_std = train_aux.mean(0), train_aux.std(0) + 1e-6
        torch.manual_seed(cfg.seed)  # the same initial weights on every process
        self.model = channels_last(build_planner(self.mcfg).to(self.device))  # encoders' fast layout
        if self.mcfg.geometric_slots:  # the camera and the bodies' heights its plane points need
            tasks = [data.episodes[e]["task"] for e in data.episode[train]]
            fit_geometry(self.model, np.asarray(objects), tasks, self.normalizer)
        self.loss = self.wrap_loss(unused=self.perception_steps > 0)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    def wrap_loss(self, unused: bool) -> torch.nn.Module:
        """The loss module; under torchrun one DistributedDataParallel forward, so gradients sync
        (over the parameters that train: the frozen encoders drop out after perception). `unused`:
        some parameters that train get no gradient (the planner's, while the perception learns), which
        DistributedDataParallel then looks for after every backward."""
        loss = PlannerLoss(
            self.model, self.cfg.aux_weight, self.cfg.position_weight, self.cfg.keypoint_weight
        )
        if self.world == 1:
            return loss
        return torch.nn.parallel.DistributedDataParallel(loss, find_unused_parameters=unused)

    def perceiving(self, step: int) -> bool:
        """Whether optimiser step `step` (from 0) belongs to the perception phase."""
        return step < self.perception_steps

    # --- steps -------------------------------------------------------------------------------
    def lr_at(self, step: int) -> float:
        """Linear warm-up, then cosine decay to a tenth (in each phase of the estimate head)."""
        cfg = self.cfg
        length = self.perception_steps if self.perceiving(step) else cfg.steps
        step = step if self.perceiving(step) else step - self.perception_steps
        if step < cfg.warmup_steps:
            return cfg.lr * (step + 1) / cfg.warmup_steps
        progress = (step - cfg.warmup_steps) / max(1, length - cfg.warmup_steps)
        return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))

    def update_step(self, step: int) -> float:
        """One optimiser step of the flow-matching loss (or, first, of perception); returns the loss."""
        perceiving = self.perceiving(step)
        if self.mcfg.estimates_objects and not perceiving:
            self.freeze_perception()
        rows, shift, gen = self.draw(step)
        batch = self.batch(rows, shift, augment=gen, images=self.estimates is None)
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr_at(step)
        self.model.train()
        loss = self.loss(batch, gen, perceiving)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        if not (torch.isfinite(loss) and torch.isfinite(norm)):
            phase = "perception" if perceiving else "planning"
            raise DsdynError(
                f"train-planner: the {phase} loss or its gradient is not finite at step {step}; no weight "
                "was changed by it: lower --lr, or --resume from the last checkpoint"
            )
        self.optimizer.step()
        return float(loss.detach())

    @torch.no_grad()
    def evaluate(self, step: int) -> dict[str, Any]:
        """Validation loss, and the error of sampled chunks against the expert's, overall and per task;
        during perception, the estimates' error on held-out frames instead. `step`: steps done."""
        if len(self.val_rows) == 0:
            return dict(self.perception_report)
        if self.perception_steps and step <= self.perception_steps and self.estimates is None:
            rows = self.perception_sample()
            errors = {**self.perception_errors(rows, self.estimate_rows(rows)), **self.keypoint_errors(rows)}
            return {f"val_{k}": v for k, v in errors.items()}
        if self.mcfg.estimates_objects:
            self.freeze_perception()
        self.model.eval()
        rng = np.random.default_rng([self.cfg.seed, 1_000_003])
        n = min(self.cfg.val_samples, len(self.val_rows))
        rows = rng.choice(self.val_rows, n, replace=False)
        shift = rng.integers(0, self.mcfg.max_shift + 1, n)
        gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + 7)
        b = self.batch(rows, shift, images=self.estimates is None)
        prefix, pad = self.model.condition(b)
        val_loss = float(self.model.loss(prefix, pad, b.actions, gen))
        aux = {}
        if b.aux is not None:  # the head's error on held-out frames, as positions and speeds
            est = self.model.aux(prefix).cpu().numpy() * self.aux_std + self.aux_mean
            true = b.aux.cpu().numpy() * self.aux_std + self.aux_mean
            aux = {
                "val_target_pos_err_cm": float(np.linalg.norm(est[:, :3] - true[:, :3], axis=1).mean() * 100),
                "val_target_pos_err_mean_cm": float(
                    np.linalg.norm(self.aux_mean[:3] - true[:, :3], axis=1).mean() * 100
                ),
            }
        noise = torch.randn(b.actions.shape, generator=gen, device=self.device)
        pred = self.normalizer.unaction(self.model.sample(prefix, pad, noise)).cpu().numpy()
        err = np.abs(pred - b.raw_actions)  # (B, H, 8)
        joint = (err[..., :7].mean(-1) * b.valid).sum(1) / b.valid.sum(1)  # rad per joint per step
        zero, previous = self.trivial_errors(rows, shift, b)
        grip = (err[..., 7] * b.valid).sum(1) / b.valid.sum(1)
        tasks = np.array(b.tasks)
        per_task = {
            t: {
                "joint_mae_rad": float(joint[tasks == t].mean()),
                "gripper_mae": float(grip[tasks == t].mean()),
            }
            for t in dict.fromkeys(b.tasks)
        }
        return {
            "val_loss": val_loss,
            "val_joint_mae_rad": float(joint.mean()),
            "val_joint_mae_zero_rad": zero,
            "val_joint_mae_previous_rad": previous,
            "val_gripper_mae": float(grip.mean()),
            "val_per_task": per_task,
            **aux,
            **self.perception_report,
        }

    def trivial_errors(self, rows: np.ndarray, shift: np.ndarray, b: Batch) -> tuple[float, float]:
        """Joint error of two trivial predictors on the same samples: zero deltas, and the previous
        action (the one executed just before the chunk) repeated over the chunk."""
        d = self.data
        order = np.argsort(rows)  # as `batch` orders them
        rows, shift = rows[order], shift[order]
        ep = d.episode[rows]
        state_step, _, _ = shift_indices(d.step[rows], self.lengths[ep], shift, self.mcfg.horizon)
        before = np.array(d.action[self.starts[ep] + np.maximum(state_step - 1, 0)])[:, :7]
        before[state_step == 0] = 0.0
        target, valid = b.raw_actions[..., :7], b.valid

        def mae(pred: np.ndarray) -> float:
            return float(((np.abs(pred - target).mean(-1) * valid).sum(1) / valid.sum(1)).mean())

        return mae(np.zeros_like(target)), mae(np.broadcast_to(before[:, None], target.shape))

    def rollouts(self) -> dict[str, Any]:
        """Closed-loop success and first-stage rate of the current weights on fixed evaluation seeds."""
        cfg = self.cfg
        policy = PlannerPolicy(self.model, self.normalizer, device=str(self.device), warmup=False)
        try:
            execute = min(cfg.rollout_execute, self.mcfg.horizon)  # a short chunk runs whole
            # On the DynBench version the demonstrations were recorded on.
            version = {e["task"]: e.get("dynbench", "v0") for e in self.data.episodes}
            tasks = tuple(make_task(f"{t}-{version[t]}").id for t in self.data.tasks)
            return closed_loop(policy, tasks, cfg.rollout_episodes, EVAL_SEED_BASE + cfg.seed, execute)
        finally:
            self.model.train()


class PlannerLoss(torch.nn.Module):
    """The flow-matching loss of a batch as one module (what DistributedDataParallel wraps)."""

    def __init__(
        self,
        model: FlowMatching,
        aux_weight: float = 0.0,
        position_weight: float = 1.0,
        keypoint_weight: float = 0.0,
    ):
        super().__init__()
        self.model, self.aux_weight, self.position_weight = model, aux_weight, position_weight
        self.keypoint_weight = keypoint_weight

    def forward(self, b: Batch, generator: torch.Generator, perceiving: bool = False) -> torch.Tensor:
        if perceiving:  # the estimate head's first phase: learn to see the objects
            return self.model.perception_loss(b, self.position_weight, self.keypoint_weight)
        prefix, pad = self.model.condition(b)
        loss = self.model.loss(prefix, pad, b.actions, generator)
        if b.aux is not None and self.aux_weight > 0:
            loss = loss + self.aux_weight * F.mse_loss(self.model.aux(prefix), b.aux)
        return loss


def _with_flow_spec(model: PlannerConfig, data: tuple[Path, ...]) -> PlannerConfig:
    """The planner takes its flow settings and image size from the data, so the runtime computes its
    inputs as in training."""
    manifests = [load_flow_manifest(d) for d in data]
    specs = {json.dumps(m["config"]["flow"], sort_keys=True) for m in manifests}
    sizes = {load_dataset_manifest(m["source"]["path"])["config"]["image_size"] for m in manifests}
    if len(specs) > 1 or len(sizes) > 1:
        raise DsdynError("the --data datasets differ in flow settings or image size; train on one kind")
    spec = json.loads(specs.pop())
    return replace(
        model,
        image_size=sizes.pop(),
        flow_method=spec["method"],
        flow_quality=spec["quality"],
        flow_stride=spec["stride"],
        flow_max_speed=spec["max_speed"],
    )


def _check_demos(data: tuple[Path, ...]) -> None:
    """A planner on state reads demonstrations directly: a flow dataset (or anything else) is refused."""
    for d in data:
        path = Path(d) / MANIFEST
        if path.is_file() and json.loads(path.read_text()).get("schema", "").startswith("dsdyn.flowset/"):
            raise DsdynError(
                f"{d} is a flow dataset; a planner on state trains on the demonstrations themselves: "
                "pass the generate-demos folder to --data"
            )
        load_dataset_manifest(d)


def _open_data(cfg: TrainPlannerConfig, rank: int, world: int) -> PlannerData:
    """The training arrays: object features read from the demos (state), or the decoded image cache,
    built by process 0 while the others wait (images)."""
    if cfg.model.inputs == "state":
        return PlannerData.from_demos(tuple(cfg.data), cfg.include_failed)
    columns = cache_columns(cfg.model)
    cache = (tuple(cfg.data), cfg.model.cameras, cfg.cache_dir, cfg.include_failed, cfg.model.flow_max_speed)
    if rank == 0:  # decoding every episode is a one-off pass: every core of this machine on it
        build_cache(*cache, columns=columns, workers=min(8, os.cpu_count() or 1))
    _barrier(world)
    data = PlannerData.open(
        build_cache(*cache, columns=columns), aux=cfg.model.aux_dim > 0, objects=cfg.model.estimates_objects
    )
    start = time.perf_counter()
    if read := data.warm(
        ("rgb", *(c for c in columns if c in MOTION))
    ):  # the images every step (or perception) reads at random
        log.info("read %.1f GB of the cache into memory in %.0f s", read / 1e9, time.perf_counter() - start)
    return data


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(
            "nccl" if torch.cuda.is_available() and os.environ.get("DSDYN_DDP_BACKEND") != "gloo" else "gloo"
        )
    return (dist.get_rank() if world > 1 else 0), world


def _barrier(world: int) -> None:
    if world > 1:
        dist.barrier()


def run(cfg: TrainPlannerConfig) -> Path:
    """Train a planner; returns the output folder (the checkpoint is `<out>/model`)."""
    rank, world = _distributed()
    out = Path(cfg.out)
    if cfg.model.inputs == "state":
        _check_demos(cfg.data)
    else:
        cfg = replace(
            cfg, model=_with_flow_spec(cfg.model, cfg.data)
        )  # also: a clear error for a wrong --data
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise DsdynError("--device cuda asked for, but torch sees no GPU; use --device cpu")
    settings = config_dict(cfg)
    # Both refused before anything is written.
    perception = _perception_from(cfg) if cfg.perception_from is not None else None
    init = _init_from(cfg) if cfg.init is not None else None
    if rank == 0:
        begin_output(out, cfg, run_options=RUN_OPTIONS, what="training", legacy=LEGACY)  # writes settings
    data = _open_data(cfg, rank, world)
    trainer = Trainer(cfg, data, rank, world)
    if init is not None:
        trainer.model.load_state_dict(init[0].state_dict())
        trainer.normalizer = init[1]
        log.info("starting from the weights of %s", cfg.init)
    if perception is not None:
        model, trainer.normalizer = perception
        seen = {k: v for k, v in model.state_dict().items() if not k.startswith("planner.")}
        trainer.model.load_state_dict(seen, strict=False)
        log.info("planning on the perception of %s", cfg.perception_from)
    start_step = 0
    if cfg.resume and (out / "resume" / "state.json").exists():
        if not (out / "resume" / "weights.safetensors").is_file():  # a resume state from before it held them
            model, _ = load_planner(out / "model", trainer.device)
            trainer.model.load_state_dict(model.state_dict())
        start_step = load_resume(out / "resume", trainer.model, trainer.optimizer)
        truncate_log(out / "metrics.jsonl", "step", start_step)
        if rank == 0:
            log.info("resuming %s at step %d", out, start_step)

    watch = Stopwatch()
    metrics = _train_loop(trainer, out, start_step, rank, watch)
    if rank == 0 and not metrics:  # resumed at its last step (killed after the final checkpoint)
        metrics = trainer.evaluate(trainer.total_steps)
    if rank == 0 and trainer.estimates is not None and not (out / ESTIMATES).is_file():
        trainer.save_estimates(out / ESTIMATES)  # a run from before they were kept, resumed at its end
    _barrier(world)
    if rank == 0:
        with watch("checkpoints"):
            save_checkpoint(trainer, out, trainer.total_steps)
        log.info("where the time went: %s", watch)
        write_manifest(
            out,
            "dsdyn.planner-run/1",
            "train-planner",
            settings,
            cfg.seed,
            inputs=[
                {"path": str(Path(d).resolve()), "manifest_sha256": sha256_file(Path(d) / MANIFEST)}
                for d in cfg.data
            ]
            + _init_input(cfg.init)
            + ([] if cfg.perception_from is None else [planner_record(cfg.perception_from, "perception")]),
            world_size=world,
            final=metrics,
            seconds={"from_step": start_step, **watch.rounded()},
            outputs={
                **{f: sha256_file(out / "model" / f) for f in FILES},
                **({ESTIMATES: sha256_file(out / ESTIMATES)} if (out / ESTIMATES).is_file() else {}),
            },
        )
        plot_curves(out / "metrics.jsonl", out / "curves.png")
        _print_summary(metrics, out)
    if world > 1:
        dist.destroy_process_group()
    return out


def _init_from(cfg: TrainPlannerConfig) -> tuple[FlowMatching, Normalizer]:
    """`--init`: the weights and normaliser of another planner checkpoint of the same model."""
    model, normalizer = load_planner(Path(cfg.init))
    mine, theirs = config_dict(cfg.model), config_dict(model.cfg)
    differ = sorted(k for k in mine if mine[k] != theirs.get(k))
    if differ:
        raise DsdynError(
            f"--init {cfg.init}: that planner is another model ({', '.join(differ)} differ); "
            "start from a checkpoint trained with the same --preset, --variant and --head"
        )
    return model, normalizer


PLANNING_FIELDS = ("variant", "max_shift", "shift_input")
"""Model fields that only the planning phase reads: `perception_from` may take a checkpoint that
differs in them (its variant with the same motion stream)."""


def _perception_from(cfg: TrainPlannerConfig) -> tuple[FlowMatching, Normalizer]:
    """`--perception-from`: a planner checkpoint whose perception this run's model can take."""
    if not cfg.model.estimates_objects:
        raise DsdynError("--perception-from takes an estimate head's perception: use it with --head estimate")
    if cfg.init is not None:
        raise DsdynError("--perception-from and --init both give the starting weights: use one")
    model, normalizer = load_planner(Path(cfg.perception_from))
    mine, theirs = config_dict(cfg.model), config_dict(model.cfg)
    differ = sorted(k for k in mine if k not in PLANNING_FIELDS and mine[k] != theirs.get(k))
    if VARIANTS[cfg.model.variant].motion != VARIANTS[model.cfg.variant].motion:
        differ.insert(0, "the motion stream")
    if differ:
        raise DsdynError(
            f"--perception-from {cfg.perception_from}: that planner perceives differently "
            f"({', '.join(differ)} differ); take one trained with the same --preset, --head and "
            "perception options"
        )
    return model, normalizer


def _init_input(init: Path | None) -> list[dict[str, str]]:
    """The manifest's record of the checkpoint `--init` started from."""
    return [] if init is None else [planner_record(init, "init")]


class Stopwatch:
    """Wall seconds of a run's parts, summed over their calls: `with watch("planning"): ...`."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, part: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - start

    def rounded(self) -> dict[str, float]:
        return {part: round(s, 3) for part, s in self.seconds.items()}

    def __str__(self) -> str:
        return ", ".join(f"{part} {s:.0f} s" for part, s in self.seconds.items()) or "nothing timed"


def _train_loop(trainer: Trainer, out: Path, start_step: int, rank: int, watch: Stopwatch) -> dict[str, Any]:
    """The optimiser steps from `start_step`, with validation, closed-loop checks and checkpoints on
    their schedules; `watch` gets each part's wall time (perception and planning steps, the estimate
    pass between them, validation, rollouts, checkpoints). Returns the last metrics."""
    cfg = trainer.cfg
    metrics: dict[str, Any] = {}
    columns = (
        TextColumn("[bold]train"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]}"),
        TextColumn("{task.fields[rate]} samples/s"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=rank != 0) as progress:
        total = trainer.total_steps
        bar = progress.add_task("train", total=total, completed=start_step, loss="-", rate="-")
        tick, losses = time.perf_counter(), []
        for step in range(start_step, total):
            perceiving = trainer.perceiving(step)
            if trainer.mcfg.estimates_objects and not perceiving and trainer.estimates is None:
                with watch("estimate_pass"):  # what update_step would do first, timed apart
                    trainer.freeze_perception()
                    if rank == 0:  # for the refiner's offline buffer
                        trainer.save_estimates(out / ESTIMATES)
            with watch("perception" if perceiving else "planning"):
                losses.append(trainer.update_step(step))
            done = step + 1
            rollout_now = (
                cfg.rollout_every > 0
                and (done % cfg.rollout_every == 0 or done == total)
                and not trainer.perceiving(step)
            )
            if done % max(1, cfg.eval_every // 5) == 0 or done == total or rollout_now:
                batch = cfg.perception_batch if trainer.perceiving(step) else cfg.batch_size
                rate = len(losses) * batch / (time.perf_counter() - tick)
                row = {
                    "step": done,
                    "train_loss": float(np.mean(losses)),
                    "lr": trainer.lr_at(step),
                    "samples_per_s": rate,
                }
                progress.update(bar, loss=f"{row['train_loss']:.3f}", rate=f"{rate:.0f}")
                if rank == 0:
                    if done % cfg.eval_every == 0 or done == total or done == trainer.perception_steps:
                        with watch("validation"):
                            metrics = trainer.evaluate(done)
                        row.update(metrics)
                    if rollout_now:
                        with watch("rollouts"):
                            row.update(trainer.rollouts())
                        metrics = {**metrics, **{k: v for k, v in row.items() if k.startswith("rollout_")}}
                        log.info(
                            "step %d: closed-loop success %.2f, first stage %.2f",
                            done,
                            row["rollout_success"],
                            row["rollout_first_stage"],
                        )
                    _append(out / "metrics.jsonl", row)
                tick, losses = time.perf_counter(), []
            if rank == 0 and done % cfg.save_every == 0 and done < total:
                with watch("checkpoints"):
                    save_checkpoint(trainer, out, done)
            progress.advance(bar)
    return metrics


def save_checkpoint(trainer: Trainer, out: Path, step: int) -> None:
    """The model folder, then the resume state (which holds the weights too: a kill between the two
    writes resumes from the older state as a whole)."""
    save_planner(out / "model", trainer.model, trainer.normalizer)
    save_resume(out / "resume", trainer.model, trainer.optimizer, step)


def _append(path: Path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def plot_curves(log_path: Path, png: Path) -> None:
    """Training and validation loss, validation joint error, and where logged the closed-loop checks
    and the estimate head's held-out target error (cm), against steps."""
    rows = read_log(log_path)
    rollouts = [r for r in rows if "rollout_success" in r]
    seen = [r for r in rows if "val_target_pos_err_cm" in r]
    panels = 2 + bool(rollouts) + bool(seen)
    fig, axes = pyplot().subplots(1, panels, figsize=(4.5 * panels, 3.2))
    ax1, ax2 = axes[:2]
    ax1.plot([r["step"] for r in rows], [r["train_loss"] for r in rows], label="train")
    val = [r for r in rows if "val_loss" in r]
    if val:
        steps = [r["step"] for r in val]
        ax1.plot(steps, [r["val_loss"] for r in val], "o-", label="validation (flow matching)")
        ax2.plot(steps, [r["val_joint_mae_rad"] for r in val], "o-", color="C2", label="planner")
        for key, label, style in (("zero", "zero deltas", "--"), ("previous", "previous action", ":")):
            if f"val_joint_mae_{key}_rad" in val[-1]:
                errors = [r.get(f"val_joint_mae_{key}_rad") for r in val]
                ax2.plot(steps, errors, style, color="gray", label=label)
        ax2.legend(fontsize=8)
    ax1.set(xlabel="step", ylabel="loss (estimate head: perception, then flow)", yscale="log")
    ax1.legend()
    ax2.set(xlabel="step", ylabel="validation joint error (rad / step)")
    if rollouts:
        steps = [r["step"] for r in rollouts]
        axes[2].plot(steps, [r["rollout_success"] for r in rollouts], "o-", label="success")
        axes[2].plot(steps, [r["rollout_first_stage"] for r in rollouts], "s--", label="first stage")
        axes[2].set(xlabel="step", ylabel="closed loop, delay 0", ylim=(-0.02, 1.02))
        axes[2].legend(fontsize=8)
    if seen:
        ax = axes[-1]
        steps = [r["step"] for r in seen]
        ax.plot(steps, [r["val_target_pos_err_cm"] for r in seen], "o-", color="C3", label="estimate")
        ax.plot(steps, [r["val_target_pos_err_mean_cm"] for r in seen], "--", color="gray", label="the mean")
        ax.set(xlabel="step", ylabel="held-out target position error (cm)", ylim=(0, None))
        ax.legend(fontsize=8)
    save_figure(fig, png)


def _print_summary(metrics: dict[str, Any], out: Path) -> None:
    print_table(
        f"validation action error, {out}",
        ("task", "joint MAE (rad)", "gripper MAE"),
        (
            (task, f"{r['joint_mae_rad']:.4f}", f"{r['gripper_mae']:.3f}")
            for task, r in metrics.get("val_per_task", {}).items()
        ),
        f"checkpoint: {out / 'model'}   curves: {out / 'curves.png'}",
    )
