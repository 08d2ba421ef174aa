"""generate-demos: record scripted-expert episodes of DynBench tasks as MCAP files."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import dsdyn
from dsdyn.configs.generate_demos import LEGACY, RUN_OPTIONS, GenerateDemosConfig
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    begin_output,
    damaged,
    recorded_hashes,
    sha256_file,
    write_manifest,
)
from dsdyn.io.episodes import SCHEMA, EpisodeError, EpisodeWriter, read_summary
from dsdyn.stages.common import by_task, parallel_map, print_table, track

log = logging.getLogger(__name__)
DATASET_SCHEMA = "dsdyn.demos/1"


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
    env: DynBenchEnv, job: Job, path: Path, image_format: str, action_noise: float = 0.0
) -> dict[str, Any]:
    """Run the task's expert for one seeded episode and write it to `path`; returns its manifest entry.

    With `action_noise`, the arm executes the expert's action plus Gaussian noise on the joint deltas
    (seeded by the episode) while the clean action is recorded as the label.
    """
    obs, info = env.reset(seed=job.seed)
    expert = env.expert()
    noise = np.random.default_rng([job.seed, 7919])
    meta = {**env.episode_meta(job.seed), "index": job.index, "dsdyn": dsdyn.__version__}
    meta["action_noise"] = action_noise
    with EpisodeWriter(path, meta, env.cameras, image_format) as writer:
        while True:
            action = env.expert_action(expert)
            executed = action
            if action_noise > 0:
                executed = action.copy()
                executed[:7] += noise.normal(0.0, action_noise * S.JOINT_DELTA_MAX).astype(np.float32)
            next_obs, _, terminated, truncated, next_info = env.step(executed)
            writer.add_step(obs, action, info["success"], _diagnostics(info))
            obs, info = next_obs, next_info
            if terminated or truncated:
                break
        summary = {"success": bool(terminated), "ended_by": "success" if terminated else "time_limit"}
        writer.finish(summary)
    return _entry(job, path, env.steps, bool(terminated), env.instruction)


def _diagnostics(info: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in info.items() if k not in ("success", "steps")}


def _entry(job: Job, path: Path, length: int, success: bool, instruction: str) -> dict[str, Any]:
    return {
        "task": job.task,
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
    if (meta["task"], meta["seed"], meta["image_size"], tuple(meta["cameras"])) != (
        job.task,
        job.seed,
        cfg.image_size,
        tuple(cfg.cameras),
    ):
        log.warning("redoing %s: made with other settings", path)
        return None
    return _entry(job, path, summary["steps"], summary["success"], meta["instruction"])


_worker_envs: dict[tuple, DynBenchEnv] = {}
"""A process's environments, by everything they are built from (one process may record several runs)."""


def _work(args: tuple[Job, str, GenerateDemosConfig]) -> dict[str, Any]:
    job, out, cfg = args
    key = (job.task, cfg.robot, cfg.image_size, tuple(cfg.cameras))
    env = _worker_envs.get(key)
    if env is None:
        env = _worker_envs[key] = DynBenchEnv(job.task, cfg.robot, cfg.image_size, cfg.cameras)
    return record_episode(env, job, Path(out) / job.file, cfg.image_format, cfg.action_noise)


def run(cfg: GenerateDemosConfig) -> Path:
    """Record the configured demonstrations; returns the dataset folder."""
    jobs = plan(cfg)
    if cfg.episodes < 1:
        raise DsdynError("--episodes must be at least 1")
    if not 16 <= cfg.image_size <= 1024:
        raise DsdynError(f"--image-size must be between 16 and 1024 pixels, not {cfg.image_size}")
    if not 0 <= cfg.action_noise <= 1:
        raise DsdynError(f"--action-noise is a fraction of the bound in [0, 1], not {cfg.action_noise}")
    if cfg.image_format not in ("png", "jpeg"):
        raise DsdynError(f"--image-format must be png or jpeg, not {cfg.image_format!r}")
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
    write_manifest(
        out, DATASET_SCHEMA, "generate-demos", settings, cfg.seed, episode_schema=SCHEMA, episodes=ordered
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
