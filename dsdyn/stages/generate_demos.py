"""generate-demos: record scripted-expert episodes of DynBench tasks as MCAP files."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import dsdyn
from dsdyn.configs.generate_demos import LEGACY, RUN_OPTIONS, GenerateDemosConfig
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import make_task, resolve_tasks, task_class
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    begin_output,
    damaged,
    recorded_hashes,
    sha256_file,
    write_manifest,
)
from dsdyn.io.checkpoints import load_planner, planner_record
from dsdyn.io.episodes import SCHEMA, EpisodeError, EpisodeWriter, read_summary
from dsdyn.models.policy import PlannerPolicy
from dsdyn.parallel import parallel_map
from dsdyn.registry import lookup
from dsdyn.runtime.agent import PlannerAgent
from dsdyn.runtime.closed_loop import planner_alone
from dsdyn.runtime.methods import METHODS
from dsdyn.stages.common import by_task, print_table, track

log = logging.getLogger(__name__)
DATASET_SCHEMA = "dsdyn.demos/1"


@dataclass(frozen=True)
class Driver:
    """DAgger: the planner agent that drives the arm, and how often the expert acts instead."""

    agent: PlannerAgent
    method: str
    beta: float


@dataclass(frozen=True)
class Job:
    """One episode to record."""

    task: str
    index: int
    seed: int
    file: str


def plan(cfg: GenerateDemosConfig) -> list[Job]:
    """Every episode of the run, in manifest order."""
    return [
        Job(task, i, cfg.seed + i, f"{task}/episode_{i:06d}.mcap")
        for task in resolve_tasks(",".join(cfg.tasks))
        for i in range(cfg.episodes)
    ]


def record_episode(
    env: DynBenchEnv,
    job: Job,
    path: Path,
    image_format: str,
    action_noise: float = 0.0,
    driver: Driver | None = None,
) -> dict[str, Any]:
    """Run the task's expert for one seeded episode and write it to `path`; returns its manifest entry.

    With `action_noise`, the arm executes the expert's action plus Gaussian noise on the joint deltas
    (seeded by the episode) while the clean action is recorded as the label. With a `driver` (DAgger),
    each step executes the expert's action with probability `beta` and the agent's otherwise; the
    expert's action is still the label, so the data covers the states the agent's mistakes lead to.
    """
    obs, info = env.reset(seed=job.seed)
    expert = env.expert()
    noise = np.random.default_rng([job.seed, 7919])
    mixture = np.random.default_rng([job.seed, 104729])
    meta = {**env.episode_meta(job.seed), "index": job.index, "dsdyn": dsdyn.__version__}
    meta["action_noise"] = action_noise
    if driver is not None:
        driver.agent.reset(job.seed)
        meta["driver"] = {"method": driver.method, "beta": driver.beta}
    with EpisodeWriter(path, meta, env.cameras, image_format) as writer:
        while True:
            action = env.expert_action(expert)
            executed = action
            if driver is not None:
                planned = driver.agent.act(env.steps, obs, env.gripper_cmd)  # every step: it keeps its chunk
                executed = action if mixture.random() < driver.beta else planned
            if action_noise > 0:
                executed = executed.copy()
                executed[:7] += noise.normal(0.0, action_noise * S.JOINT_DELTA_MAX).astype(np.float32)
            next_obs, _, terminated, truncated, next_info = env.step(executed)
            writer.add_step(obs, action, info["success"], _diagnostics(info))
            obs, info = next_obs, next_info
            if terminated or truncated:
                break
        summary = {"success": bool(terminated), "ended_by": "success" if terminated else "time_limit"}
        writer.finish(summary)
    entry = _entry(job, path, env.steps, bool(terminated), env.instruction)
    return entry if driver is None else {**entry, "driver": "policy"}


def _diagnostics(info: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in info.items() if k not in ("success", "steps")}


def _entry(job: Job, path: Path, length: int, success: bool, instruction: str) -> dict[str, Any]:
    task = make_task(job.task)
    return {
        "task": task.name,
        "dynbench": task.version,
        "index": job.index,
        "seed": job.seed,
        "file": job.file,
        "length": length,
        "success": success,
        "instruction": instruction,
        "sha256": sha256_file(path),
        "bytes": path.stat().st_size,
    }


def existing_entry(
    out: Path, job: Job, cfg: GenerateDemosConfig, recorded: dict[str, str] | None = None
) -> dict[str, Any] | None:
    """The manifest entry of an episode already on disk, if it is complete, from this run's settings
    and, where the previous manifest recorded its sha256 (`recorded`), still those bytes."""
    path = out / job.file
    if not path.exists():
        return None
    if damaged(path, (recorded or {}).get(job.file)):
        log.warning("redoing %s: damaged (not the bytes its manifest recorded)", path)
        return None
    try:
        meta, summary = read_summary(path)
    except EpisodeError as exc:
        log.warning("redoing %s", exc)
        return None
    task = make_task(job.task)
    if (
        meta["task"],
        meta.get("dynbench", "v0"),
        meta["seed"],
        meta["image_size"],
        tuple(meta["cameras"]),
    ) != (
        task.name,
        task.version,
        job.seed,
        cfg.image_size,
        tuple(cfg.cameras),
    ):
        log.warning("redoing %s: made with other settings", path)
        return None
    return _entry(job, path, summary["steps"], summary["success"], meta["instruction"])


_worker_envs: dict[tuple, DynBenchEnv] = {}
"""A process's environments, by everything they are built from (one process may record several runs)."""
_worker_drivers: dict[tuple, Driver] = {}
"""A process's DAgger agents, by checkpoint and method (loaded once per process)."""


def _work(args: tuple[Job, str, GenerateDemosConfig]) -> dict[str, Any]:
    job, out, cfg = args
    key = (job.task, cfg.robot, cfg.image_size, tuple(cfg.cameras))
    env = _worker_envs.get(key)
    if env is None:
        env = _worker_envs[key] = DynBenchEnv(job.task, cfg.robot, cfg.image_size, cfg.cameras)
    driver = None
    if cfg.policy is not None:
        key = (str(cfg.policy), cfg.method, cfg.beta, cfg.execute)
        if key not in _worker_drivers:
            torch.set_num_threads(1)  # batch-1 inference beside the simulator: one thread is fastest
            policy = PlannerPolicy(*load_planner(cfg.policy))
            agent = PlannerAgent(METHODS[cfg.method], policy, delay=0, execute=max(cfg.execute, 1))
            _worker_drivers[key] = Driver(agent, cfg.method, cfg.beta)
        driver = _worker_drivers[key]
    return record_episode(env, job, Path(out) / job.file, cfg.image_format, cfg.noise_of(job.task), driver)


def check_policy(cfg: GenerateDemosConfig) -> GenerateDemosConfig:
    """--policy: a planner this recording can run (its cameras recorded, at their size, a method of
    its variant); returns the config with the method filled in."""
    if cfg.policy is None:
        return cfg
    if not 0 <= cfg.beta <= 1:
        raise DsdynError(f"--beta is the probability the expert acts on a step, in [0, 1], not {cfg.beta}")
    model, _ = load_planner(cfg.policy)
    planner = model.cfg
    name = cfg.method or planner_alone(planner.variant)
    method = lookup(METHODS, name, "method")
    if method.scheme is None or method.refiners or not planner.serves(method.variant):
        raise DsdynError(
            f"--method {name} does not run {cfg.policy} alone (a {planner.variant} planner): "
            f"leave --method out for {planner_alone(planner.variant)}"
        )
    missing = [c for c in planner.cameras if c not in cfg.cameras]
    if missing or (planner.cameras and planner.image_size != cfg.image_size):
        raise DsdynError(
            f"{cfg.policy} reads {', '.join(planner.cameras)} at {planner.image_size} px: record them with "
            f"--cameras {','.join(planner.cameras)} --image-size {planner.image_size}"
        )
    if not 0 <= cfg.execute <= planner.horizon:
        raise DsdynError(
            f"--execute takes 0..{planner.horizon} (the chunk of {cfg.policy}), not {cfg.execute}"
        )
    return replace(cfg, method=name)


def run(cfg: GenerateDemosConfig) -> Path:
    """Record the configured demonstrations; returns the dataset folder."""
    jobs = plan(cfg)
    if cfg.episodes < 1:
        raise DsdynError("--episodes must be at least 1")
    if not 16 <= cfg.image_size <= 1024:
        raise DsdynError(f"--image-size must be between 16 and 1024 pixels, not {cfg.image_size}")
    if cfg.action_noise is not None and not 0 <= cfg.action_noise <= 1:
        raise DsdynError(f"--action-noise is a fraction of the bound in [0, 1], not {cfg.action_noise}")
    for task, noise in cfg.task_noise:
        task_class(task, "task in --task-noise")
        if not 0 <= noise <= 1:
            raise DsdynError(f"--task-noise {task}={noise}: the noise is a fraction of the bound in [0, 1]")
    if cfg.image_format not in ("png", "jpeg"):
        raise DsdynError(f"--image-format must be png or jpeg, not {cfg.image_format!r}")
    cfg = check_policy(cfg)
    out = Path(cfg.out)
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="demo generation", legacy=LEGACY)
    recorded = recorded_hashes(out) if cfg.resume else {}

    entries: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        entry = existing_entry(out, job, cfg, recorded) if cfg.resume else None
        if entry is None:
            todo.append(job)
        else:
            entries[job.file] = entry

    start = time.perf_counter()
    work = [(job, str(out), cfg) for job in todo]
    for entry in track(parallel_map(_work, work, cfg.workers), len(jobs), len(entries), "episodes"):
        entries[entry["file"]] = entry
    seconds = time.perf_counter() - start

    ordered = [entries[job.file] for job in jobs]
    inputs = [] if cfg.policy is None else [planner_record(cfg.policy, "policy")]
    write_manifest(
        out,
        DATASET_SCHEMA,
        "generate-demos",
        settings,
        cfg.seed,
        inputs=inputs,
        episode_schema=SCHEMA,
        episodes=ordered,
    )
    _print_summary(ordered, seconds, len(todo), out)
    return out


def _print_summary(entries: list[dict[str, Any]], seconds: float, recorded: int, out: Path) -> None:
    rate = recorded / seconds * 60 if seconds > 0 else float("nan")
    print_table(
        f"demonstrations in {out}",
        ("task", "episodes", "success", "mean steps", "MB"),
        (
            (
                task,
                str(len(rows)),
                f"{sum(e['success'] for e in rows) / len(rows):.0%}",
                f"{sum(e['length'] for e in rows) / len(rows):.0f}",
                f"{sum(e['bytes'] for e in rows) / 1e6:.2f}",
            )
            for task, rows in by_task(entries).items()
        ),
        f"recorded {recorded} episodes in {seconds:.1f} s ({rate:.1f} episodes/min)",
    )
