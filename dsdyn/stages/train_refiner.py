"""train-refiner: the Res-Refiner on top of a frozen planner, by DAgger (dagger: the scripted expert's
labels on the refiner's own episodes and the demonstrations', the default), RLPD (rl), SFT on the
demonstrations' labels (sft) or RL without a planner (scratch).

The refiner acts through the same runtime as `dsdyn eval` (PlannerAgent: live flow, roll-forward,
chunk execution at the training delay), adding its residual to every planned action. Each RL batch is
half demonstrations (with residual labels, see `offline_buffer`) and half online experience; the
reward is 1 on the step an episode succeeds and 0 otherwise. Checkpoints are saved at episode
boundaries, with the replay buffer and every random generator, so `--resume` continues a killed run.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, replace
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dsdyn.configs.train_refiner import LEGACY, REFINER_SEED_BASE, RUN_OPTIONS, TrainRefinerConfig
from dsdyn.dynbench.base import Task
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.spec import clip_action
from dsdyn.dynbench.tasks import make_task, resolve_tasks
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    MANIFEST,
    begin_output,
    sha256_file,
    write_manifest,
)
from dsdyn.io.checkpoints import (
    REFINER_FILES,
    atomic_dir,
    load_planner,
    load_refiner,
    planner_folder,
    save_refiner,
)
from dsdyn.io.episodes import Episode, listed_episodes, load_dataset_manifest, read_episode
from dsdyn.io.estimates import PlannerEstimates, load_estimates, with_measured_robot
from dsdyn.io.plots import pyplot, read_log, save_figure
from dsdyn.io.replay import ReplayBuffer, sample_mixed
from dsdyn.models.inputs import OBJECT_DIM
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy, refiner_inputs
from dsdyn.models.refiner import Refiner
from dsdyn.models.rlpd import Batch, Learner, random_shift, sft_loss
from dsdyn.registry import lookup
from dsdyn.runtime.agent import PlannerAgent, residual_shares
from dsdyn.runtime.executor import scheme
from dsdyn.runtime.methods import METHODS
from dsdyn.stages.common import truncate_log

log = logging.getLogger(__name__)
EVAL_SEEDS = REFINER_SEED_BASE + 90_000_000


class ScratchAgent:
    """Scratch mode: no planner; the refiner's output is the whole action (planned action = 0)."""

    def __init__(self, refiner: RefinerPolicy):
        self.refiner = refiner

    def reset(self, seed: int) -> None:
        pass

    def observe(self, step: int, obs: dict) -> dict:
        return obs

    def act(self, step: int, obs: dict, gripper_cmd: float) -> np.ndarray:
        return clip_action(self.refiner(obs, np.zeros(8, np.float32))).astype(np.float32)


# --- the offline half ----------------------------------------------------------------------------
def demo_observation(ep: Episode, t: int, context: np.ndarray | None = None) -> dict:
    """Step t of a recorded episode as the runtime's observation; `context` is the episode's
    `Task.context` (computed here when not given: pass it when stepping through a whole episode)."""
    if context is None:
        context = make_task(ep.task).context(ep.meta["params"])
    obs = {c: ep.images[c][t] for c in ep.images}
    obs.update({k: v[t] for k, v in ep.state.items()}, instruction=ep.instruction)
    obs.update(privileged=ep.privileged[t], context=context)
    return obs


def offline_buffer(
    cfg: TrainRefinerConfig,
    model: Refiner,
    policy: PlannerPolicy | None,
    estimates: PlannerEstimates | None = None,
) -> ReplayBuffer:
    """Demonstrations as refiner transitions, with residual labels.

    A demonstration step's label is the expert's action minus the frozen planner's action at that
    step, clipped to the residual bound. The planner's action comes from the runtime exactly as at
    execution: a PlannerAgent of the training method and delay steps through the recorded observations
    (live flow from the recorded frames, the state rolled forward over the actions still buffered), so
    "planner's action at step t" is what the executor would have run at t had the expert's
    observations come in. In scratch mode the label is the expert action itself. Reward 1 and done on
    the last step of each (successful) demonstration.

    With `estimates` (the planner's estimate pass, `dsdyn.io.estimates`), a demonstration the planner
    trained on takes its perception's estimates from there, and neither the flow nor the planner's
    frames are made or read for it (only the refiner's own cameras, if it has any).
    """
    listed = []
    for task in cfg.tasks:
        # islice: the demonstrations past max_demos are never read (nor their PNGs decoded)
        found = list(islice(listed_episodes(cfg.demos, tasks=(task,)), cfg.max_demos))
        if not found:
            raise DsdynError(
                f"{cfg.demos} has no successful {task} demonstrations; record some with generate-demos"
            )
        listed += found
    # the frames the refiner reads, or those its planner's perception reads for a refiner on estimates
    cameras = policy.cfg.cameras if model.cfg.inputs == "estimate" else model.cfg.cameras
    episodes, from_file = [], []  # from_file: each demonstration's estimated part from the file, or None
    for entry, path in listed:
        part = estimates.of(entry.get("sha256"), entry["length"]) if estimates is not None else None
        seen = model.cfg.cameras if part is not None else cameras
        episodes.append(read_episode(path, cameras=seen, images=bool(seen)))
        from_file.append(part)
    if estimates is not None:
        log.info(
            "offline buffer: %d of %d demonstrations read from %s",
            sum(p is not None for p in from_file),
            len(from_file),
            estimates.path,
        )
    rows = sum(len(e) + 1 for e in episodes)
    labels = cfg.demo_labels
    buffer = ReplayBuffer(rows, image_shape(model.cfg), model.cfg.state_dim, 8)
    agent = _agent(cfg, policy, None) if policy is not None else None
    every = model.cfg.act_every  # a row per decision of the refiner, its label the mean over its steps
    for ep, part in zip(episodes, from_file):
        if agent is not None:
            agent.reset(ep.meta["seed"])
        task = make_task(ep.task)
        context = task.context(ep.meta["params"])
        shaped = Shaping(task, cfg.shaping, cfg.rlpd.discount, ep.diagnostics_at(0), cfg.shaping_terms)
        # each step as the runtime sees it (with its motion stream), then the planner's action there
        observed = [demo_observation(ep, t, context) for t in range(len(ep))]
        if part is not None:  # the perception's reading of each step, from the planner's estimate pass
            read = with_measured_robot(part, observed)
            observed = [dict(o, estimate=e) for o, e in zip(observed, read)]
        else:
            if agent is not None:
                observed = [agent.observe(t, obs) for t, obs in enumerate(observed)]
            if model.cfg.inputs == "estimate":  # what the perception reads of each step, batched over
                # the episode; the planner reads the same estimates instead of its images at each chunk
                read = policy.estimate_objects_batch(observed)
                observed = [dict(o, estimate=e) for o, e in zip(observed, read)]
        if agent is None:
            planned_at = [np.zeros(8, np.float32)] * len(ep)
        else:
            gripper = ep.state["gripper_cmd"][:, 0]
            planned_at = [agent.act_observed(t, obs, float(gripper[t])) for t, obs in enumerate(observed)]
        targets: list[np.ndarray] = []
        for t, (obs, planned) in enumerate(zip(observed, planned_at)):
            targets.append(ep.actions[t] - planned)  # the planned action is zero in scratch mode
            images, state = refiner_inputs(obs, model.cfg)
            if t == 0:
                buffer.start(images, state, planned)
                continue
            shaped.step(ep.diagnostics_at(t))
            if t % every == 0:
                u = _label(model, targets[:-1])
                reward = shaped.reward()
                buffer.step(u, reward, False, images, state, planned, label=u if labels else None)
                targets = targets[-1:]
        u = _label(model, targets)  # the last step's outcome is not recorded: its state stands for it
        shaped.step(ep.diagnostics_at(len(ep) - 1))
        reward = 1.0 + shaped.reward()
        buffer.step(u, reward, True, images, state, np.zeros(8, np.float32), label=u if labels else None)
    return buffer


class Shaping:
    """Potential-based reward shaping of one episode's rows: each control step's diagnostics come in
    through `step`; `reward()` is the shaping term of the row that ends now, weight * (discount^k *
    potential(now) - potential(row start)) over its k steps, and starts the next row. `terms`: the
    task's progress as it is, or its stages alone (the whole part)."""

    def __init__(
        self,
        task: Task,
        weight: float,
        discount: float,
        diagnostics: dict[str, float],
        terms: str = "progress",
    ):
        self.task, self.weight, self.discount, self.stages = task, weight, discount, terms == "stages"
        self.start = self.now = self.potential(diagnostics) if weight else 0.0
        self.steps = 0

    def potential(self, diagnostics: dict[str, float]) -> float:
        value = self.task.potential(diagnostics)
        return float(math.floor(value)) if self.stages else value

    def step(self, diagnostics: dict[str, float]) -> None:
        self.steps += 1
        if self.weight:
            self.now = self.potential(diagnostics)

    def reward(self) -> float:
        term = self.weight * (self.discount**self.steps * self.now - self.start)
        self.start, self.steps = self.now, 0
        return float(term)


class ExpertLabels:
    """DAgger's labels for one online episode: the task's scripted expert follows the episode (its
    phase machine sees every state the refiner reaches) and `observe`, called before each control
    step, notes the residual it asks for there, its action minus the planned one (the whole action
    in scratch mode); `row()` is the label of the decision that ends now, the mean over its steps as
    u (clipped inside the bound), and `stats()` how often the expert asked for more than the bound."""

    def __init__(self, env: DynBenchEnv, model: Refiner):
        self.env, self.model = env, model
        self.expert = env.expert()
        self.targets: list[np.ndarray] = []
        self.rows = self.saturated = 0

    def observe(self, planned: np.ndarray | None) -> None:
        action = self.env.expert_action(self.expert)
        self.targets.append(action if planned is None else action - planned)

    def row(self) -> np.ndarray:
        u = _label(self.model, self.targets)
        self.rows += 1
        self.saturated += int((np.abs(u) >= 0.95).any())
        self.targets = []
        return u

    def stats(self) -> dict[str, float]:
        """The share of labelled rows with a dimension at 95% of the bound or beyond."""
        return {"expert_label_saturated": self.saturated / max(1, self.rows)}


def _label(model: Refiner, targets: list[np.ndarray]) -> np.ndarray:
    """u for the mean of one decision's targets (residuals, or whole actions in scratch mode)."""
    return model.from_action(torch.as_tensor(np.mean(targets, axis=0, dtype=np.float32))).numpy()


def image_shape(cfg) -> tuple[int, int, int, int]:
    """The replay buffer's images per row: (cameras, S, S, 3); no cameras for a refiner on state."""
    return (len(cfg.cameras), cfg.image_size, cfg.image_size, 3)


# --- the run -------------------------------------------------------------------------------------
def _agent(cfg: TrainRefinerConfig, policy: PlannerPolicy, refiner: RefinerPolicy | None) -> PlannerAgent:
    return PlannerAgent(METHODS[cfg.method], policy, cfg.delay, cfg.execute, refiner=refiner)


class RefinerRun:
    """Model, learner, buffers, generators and counters of one training run."""

    def __init__(self, cfg: TrainRefinerConfig, policy: PlannerPolicy | None, init: dict | None = None):
        self.cfg, self.policy = cfg, policy
        self.device = torch.device(cfg.device)
        torch.manual_seed(cfg.seed)
        self.model = Refiner(cfg.model).to(self.device)
        if init is not None:  # --init-from: before the learner copies the target critic
            self.model.load_state_dict(init)
        self.learner = Learner(self.model, cfg.rlpd, self.device)
        self.rng = np.random.default_rng([cfg.seed, 11])
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed + 13)
        self.act_generator = torch.Generator(device=self.device).manual_seed(cfg.seed + 17)
        # Each episode adds one row beyond its steps, and the last may run past env_steps.
        rows = 2 * cfg.env_steps + max(make_task(t).time_limit for t in cfg.tasks) + 2
        self.online = (
            ReplayBuffer(rows, image_shape(cfg.model), cfg.model.state_dim, 8) if cfg.online else None
        )
        self.estimates = planner_estimates(cfg, policy)
        start = time.perf_counter()
        self.offline = offline_buffer(cfg, self.model, policy, self.estimates)
        self.buffer_seconds = time.perf_counter() - start
        self.env_steps = self.updates = self.episodes = 0
        self.envs: dict[str, DynBenchEnv] = {}
        self.seconds = {"env": 0.0, "update": 0.0, "eval": 0.0}
        """Wall time of acting in training episodes, of updates, and of evaluation episodes."""
        self.bound = cfg.model.bound.numpy()
        self.perception = policy.estimate_objects if cfg.model.inputs == "estimate" else None

    def env(self, task: str) -> DynBenchEnv:
        if task not in self.envs:
            size = self.policy.cfg.image_size if self.policy is not None else 64
            cameras = tuple(
                dict.fromkeys(self.cfg.model.cameras + (self.policy.cfg.cameras if self.policy else ()))
            )
            self.envs[task] = DynBenchEnv(
                task, image_size=size, cameras=cameras, time_limit=self.cfg.episode_steps
            )
        return self.envs[task]

    def agent(self, actor: RefinerPolicy) -> PlannerAgent | ScratchAgent:
        return ScratchAgent(actor) if self.policy is None else _agent(self.cfg, self.policy, actor)

    # --- data -------------------------------------------------------------------------------
    def batch(self) -> Batch:
        """Half offline, half online (offline_ratio), DrQ-shifted, on the device."""
        cfg, dev = self.cfg, self.device
        raw = sample_mixed(
            self.offline,
            self.online,
            self.rng,
            cfg.batch_size,
            cfg.offline_ratio,
            cfg.rlpd.n_step,
            cfg.rlpd.discount**cfg.model.act_every,  # a row spans act_every control steps
        )
        t = {k: torch.as_tensor(v, device=dev) for k, v in raw.items()}
        for k in ("images", "next_images"):
            t[k] = random_shift(t[k], cfg.drq_pad, self.generator)
        return Batch(**t)

    # --- acting -----------------------------------------------------------------------------
    def episode(self, task: str, seed: int, train: bool) -> dict[str, Any]:
        """One episode; while training, every step goes to the online buffer and triggers updates."""
        env = self.env(task)
        # The same per-step policy as eval and deploy, sampling while training.
        rlpd, explores = self.cfg.rlpd, train and not self.cfg.supervised  # DAgger acts as it will run
        noise = rlpd.exploration_noise if rlpd.algorithm == "td3" and explores else None
        generator = self.act_generator if explores else None
        actor = RefinerPolicy(
            self.model, self.cfg.device, generator, noise, rlpd.exploration_hold, self.perception
        )
        agent = self.agent(actor)
        obs, diag = env.reset(seed=seed)
        agent.reset(seed)
        shaped = Shaping(env.task, self.cfg.shaping, self.cfg.rlpd.discount, diag, self.cfg.shaping_terms)
        teacher = ExpertLabels(env, self.model) if train and self.cfg.expert_labels else None
        residuals: list[np.ndarray] = []
        info: dict[str, float] = {}
        self.model.eval()
        tick = time.perf_counter()
        action = agent.act(env.steps, obs, env.gripper_cmd)
        if train:
            first_row = self.online.size
            self.online.start(*actor.last[:3])
        u = actor.last[3]  # the refiner's latest decision, held until its next (act_every steps)
        while True:
            if self.policy is not None:
                residuals.append(agent.last_residual)
            if teacher is not None:
                teacher.observe(agent.last_planned if self.policy is not None else None)
            obs, _, terminated, truncated, diag = env.step(action)
            shaped.step(diag)
            if train:
                self.env_steps += 1
            if terminated:
                if train:
                    images, state = actor.inputs(agent.observe(env.steps, obs))
                    label = teacher.row() if teacher is not None else None
                    reward = 1.0 + shaped.reward()
                    self.online.step(u, reward, True, images, state, np.zeros(8, np.float32), label=label)
                break
            action = agent.act(env.steps, obs, env.gripper_cmd)  # also the next row's planned action
            if train and actor.decided:  # a decision ends the previous one's row
                label = teacher.row() if teacher is not None else None
                self.online.step(u, shaped.reward(), False, *actor.last[:3], label=label)
                u = actor.last[3]
            if (
                train
                and self.env_steps >= self.cfg.learning_starts
                and self.env_steps % self.cfg.update_every == 0
            ):
                self.seconds["env"] += time.perf_counter() - tick
                info = self.update()
                self.model.eval()
                tick = time.perf_counter()
            if truncated:
                break
        self.seconds["env" if train else "eval"] += time.perf_counter() - tick
        if train:
            self.episodes += 1
            if terminated and self.cfg.success_labels:  # filtered BC: what worked is a label
                self.online.label_episode(first_row)
        return {
            "success": bool(terminated),
            "steps": env.steps,
            **residual_shares(residuals, self.bound),
            **(teacher.stats() if teacher is not None else {}),
            **info,
        }

    def update(self) -> dict[str, float]:
        if self.cfg.supervised:  # DAgger: utd_ratio supervised steps on the labelled rows of both halves
            losses = [self.sft_step()["sft_loss"] for _ in range(self.cfg.utd_ratio)]
            return {"sft_loss": float(np.mean(losses))}
        start = time.perf_counter()
        info = self.learner.update([self.batch() for _ in range(self.cfg.utd_ratio)], self.generator)
        self.updates += 1
        self.seconds["update"] += time.perf_counter() - start
        return info

    def sft_step(self) -> dict[str, float]:
        start = time.perf_counter()
        self.model.train()
        loss = sft_loss(self.model, self.batch())
        self.learner.actor_opt.zero_grad(set_to_none=True)
        self.learner.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.learner.actor_opt.step()
        self.learner.critic_opt.step()  # the encoder's parameters live in the critic's optimiser
        self.updates += 1
        self.seconds["update"] += time.perf_counter() - start
        return {"sft_loss": float(loss.detach())}

    def evaluate(self) -> dict[str, Any]:
        """Success over the fixed evaluation seeds, deterministic refiner, every task."""
        if self.cfg.eval_episodes == 0:
            return {}
        rows = [
            self.episode(task, EVAL_SEEDS + i, train=False)
            for task in self.cfg.tasks
            for i in range(self.cfg.eval_episodes)
        ]
        shares = [r for r in rows if "residual_under_80" in r]
        out = {"success_rate": float(np.mean([r["success"] for r in rows])), "eval_episodes": len(rows)}
        if shares:
            for k in ("residual_under_80", "residual_under_95", "residual_mean"):
                out[k] = float(np.mean([r[k] for r in shares]))
        return out

    # --- checkpoints ------------------------------------------------------------------------
    def save(self, out: Path, trained_with: dict) -> None:
        save_refiner(out / "model", self.model, trained_with)
        with atomic_dir(out / "resume") as tmp:
            torch.save(
                {
                    "model": self.model.state_dict(),
                    "target": self.learner.target.state_dict(),
                    "log_alpha": self.learner.log_alpha.detach(),
                    **{f"opt_{k}": o.state_dict() for k, o in self.learner.optimizers().items()},
                    "generator": self.generator.get_state(),
                    "act_generator": self.act_generator.get_state(),
                },
                tmp / "learner.pt",
            )
            if self.online is not None:
                self.online.save(tmp / "online.npz")
            state = {
                "env_steps": self.env_steps,
                "updates": self.updates,
                "episodes": self.episodes,
                "seconds": self.seconds,
                "rng": self.rng.bit_generator.state,
            }
            (tmp / "state.json").write_text(json.dumps(state))

    def load(self, folder: Path) -> None:
        try:
            saved = torch.load(folder / "learner.pt", weights_only=True)
            state = json.loads((folder / "state.json").read_text())
            self.model.load_state_dict(saved["model"])
            self.learner.target.load_state_dict(saved["target"])
            with torch.no_grad():
                self.learner.log_alpha.copy_(saved["log_alpha"])
            for k, o in self.learner.optimizers().items():
                o.load_state_dict(saved[f"opt_{k}"])
            self.generator.set_state(saved["generator"])
            self.act_generator.set_state(saved["act_generator"])
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise DsdynError(
                f"{folder}: unreadable resume state ({exc}); use --overwrite to start again"
            ) from exc
        if self.online is not None:
            self.online.load(folder / "online.npz")
        self.env_steps, self.updates, self.episodes = state["env_steps"], state["updates"], state["episodes"]
        self.learner.updates = self.updates  # the actor's schedule (actor_starts, policy_frequency)
        self.seconds.update(state["seconds"])
        self.rng.bit_generator.state = state["rng"]


def run(cfg: TrainRefinerConfig) -> Path:
    """Train a refiner; returns the output folder (the checkpoint is `<out>/model`)."""
    cfg = _normalise(cfg)
    out = Path(cfg.out)
    policy = _planner_policy(cfg)  # a wrong planner or init fails before the output folder is touched
    planner_sha = sha256_file(planner_folder(cfg.planner) / "model.safetensors") if policy else None
    init = _initial_weights(cfg, planner_sha)
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="refiner training", legacy=LEGACY)
    trained_with = {
        "planner": str(cfg.planner) if policy else None,
        "planner_sha256": planner_sha,
        "method": cfg.method if policy else None,
        "delay": cfg.delay,
        "execute": cfg.execute,
        "tasks": list(cfg.tasks),
    }
    run_ = RefinerRun(cfg, policy, init)
    if cfg.resume and (out / "resume" / "state.json").exists():
        run_.load(out / "resume")
        key = "env_steps" if cfg.online else "updates"  # what the run's progress is counted in
        truncate_log(out / "metrics.jsonl", key, getattr(run_, key))
        log.info("resuming %s at %d env steps, %d updates", out, run_.env_steps, run_.updates)
    elif (out / "metrics.jsonl").exists():
        (out / "metrics.jsonl").unlink()
    if cfg.online:
        final = _train_online(run_, out, trained_with)
    else:
        final = _train_sft(run_, out, trained_with)
    run_.save(out, trained_with)
    timing = {
        "update_ms": 1e3 * run_.seconds["update"] / max(1, run_.updates),
        "env_step_ms": 1e3 * run_.seconds["env"] / max(1, run_.env_steps) if cfg.online else None,
        "eval_s": run_.seconds["eval"],
        "wall_s": sum(run_.seconds.values()),
        "offline_buffer_s": run_.buffer_seconds,
    }
    inputs = {
        "demos_manifest_sha256": sha256_file(Path(cfg.demos) / MANIFEST),
        "planner_sha256": trained_with["planner_sha256"],
        "init_from_sha256": sha256_file(planner_folder(cfg.init_from) / "model.safetensors")
        if cfg.init_from
        else None,
        "planner_estimates_sha256": sha256_file(run_.estimates.path) if run_.estimates else None,
    }
    outputs = {f: sha256_file(out / "model" / f) for f in REFINER_FILES}
    write_manifest(
        out,
        "dsdyn.refiner-run/1",
        "train-refiner",
        settings,
        cfg.seed,
        inputs=inputs,
        final=final,
        timing=timing,
        outputs=outputs,
    )
    plot_curve(out / "metrics.jsonl", out / "curve.png", "env_steps" if cfg.online else "updates")
    Console().print(
        f"[bold]{cfg.mode}[/] refiner: success {final.get('success_rate', float('nan')):.0%} over "
        f"{final.get('eval_episodes', 0)} episodes; {timing['update_ms']:.0f} ms per update; "
        f"checkpoint {out / 'model'}, curve {out / 'curve.png'}"
    )
    return out


TRAIN_INFO = ("critic_loss", "q", "alpha", "entropy", "sft_loss", "expert_label_saturated")
"""What the last training episode's row adds to the metrics at each evaluation."""


def _train_online(run_: RefinerRun, out: Path, trained_with: dict) -> dict[str, Any]:
    cfg = run_.cfg
    final: dict[str, Any] = {}
    if run_.env_steps == 0:
        final = _log_eval(run_, out, {})
    next_eval = (run_.env_steps // cfg.eval_every + 1) * cfg.eval_every
    next_save = (run_.env_steps // cfg.save_every + 1) * cfg.save_every
    with _progress() as bar:
        task_id = bar.add_task(
            f"{cfg.mode} {','.join(cfg.tasks)}", total=cfg.env_steps, completed=run_.env_steps
        )
        while run_.env_steps < cfg.env_steps:
            task = cfg.tasks[run_.episodes % len(cfg.tasks)]
            seed = REFINER_SEED_BASE + cfg.seed * 100_000 + run_.episodes
            before = run_.env_steps
            row = run_.episode(task, seed, train=True)
            bar.advance(task_id, run_.env_steps - before)
            train_info = {k: row[k] for k in TRAIN_INFO if k in row}
            if run_.env_steps >= next_eval or run_.env_steps >= cfg.env_steps:
                final = _log_eval(run_, out, train_info)
                next_eval += cfg.eval_every * max(1, (run_.env_steps - next_eval) // cfg.eval_every + 1)
            if run_.env_steps >= next_save and run_.env_steps < cfg.env_steps:
                run_.save(out, trained_with)
                next_save += cfg.save_every * max(1, (run_.env_steps - next_save) // cfg.save_every + 1)
    return final or _log_eval(run_, out, {})


def _train_sft(run_: RefinerRun, out: Path, trained_with: dict) -> dict[str, Any]:
    cfg = run_.cfg
    final: dict[str, Any] = {}
    if run_.updates == 0:
        final = _log_eval(run_, out, {})
    with _progress() as bar:
        task_id = bar.add_task(f"sft {','.join(cfg.tasks)}", total=cfg.sft_steps, completed=run_.updates)
        losses = []
        while run_.updates < cfg.sft_steps:
            losses.append(run_.sft_step()["sft_loss"])
            bar.advance(task_id)
            if run_.updates % cfg.eval_every == 0 or run_.updates == cfg.sft_steps:
                final = _log_eval(run_, out, {"sft_loss": float(np.mean(losses))})
                losses = []
            if run_.updates % cfg.save_every == 0 and run_.updates < cfg.sft_steps:
                run_.save(out, trained_with)
    return final or _log_eval(run_, out, {})


def _log_eval(run_: RefinerRun, out: Path, train_info: dict) -> dict[str, Any]:
    row = {"env_steps": run_.env_steps, "updates": run_.updates, "episodes": run_.episodes, **train_info}
    row.update(run_.evaluate())
    with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    return row


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()
    )


def _planner_policy(cfg: TrainRefinerConfig) -> PlannerPolicy | None:
    if cfg.mode == "scratch":
        return None
    method = METHODS[cfg.method]
    if cfg.planner is None:
        raise DsdynError(f"--mode {cfg.mode} needs --planner (a {method.variant} planner from train-planner)")
    model, normalizer = load_planner(cfg.planner, cfg.device)
    if not model.cfg.serves(method.variant):
        raise DsdynError(
            f"method {cfg.method} runs a {method.variant} planner, but {cfg.planner} is {model.cfg.variant}"
        )
    if cfg.model.inputs == "estimate":
        if not model.cfg.estimates_objects or model.cfg.object_dim != OBJECT_DIM:
            raise DsdynError(
                f"--inputs estimate reads the perception of a planner with the estimate head; "
                f"{cfg.planner} has none (train one with --head estimate, or use --inputs {model.cfg.inputs})"
            )
    elif model.cfg.inputs != cfg.model.inputs:
        raise DsdynError(
            f"{cfg.planner} is a planner on {model.cfg.inputs}; "
            f"train its refiner with --inputs {model.cfg.inputs}"
        )
    size = load_dataset_manifest(cfg.demos)["config"]["image_size"]
    if model.cfg.inputs == "images" and size != model.cfg.image_size:
        raise DsdynError(
            f"{cfg.demos} has {size}px images but the planner was trained on {model.cfg.image_size}px"
        )
    if cfg.execute > model.cfg.horizon:
        raise DsdynError(
            f"--execute {cfg.execute} exceeds the planner's chunk of {model.cfg.horizon} actions"
        )
    return PlannerPolicy(model, normalizer, device=cfg.device, seed=cfg.seed)


def planner_estimates(cfg: TrainRefinerConfig, policy: PlannerPolicy | None) -> PlannerEstimates | None:
    """The planner's saved estimates for the offline buffer (--planner-estimates, a planner with the
    estimate head that saved them), else None."""
    if not cfg.planner_estimates or policy is None or not policy.cfg.estimates_objects:
        return None
    return load_estimates(cfg.planner, policy.model)


def _initial_weights(cfg: TrainRefinerConfig, planner_sha: str | None) -> dict | None:
    """The weights of --init-from, checked to be a refiner of this run's shape on this run's planner."""
    if cfg.init_from is None:
        return None
    if cfg.mode != "rl":
        raise DsdynError(f"--init-from starts an rl run from another refiner; not for --mode {cfg.mode}")
    model, trained_with = load_refiner(cfg.init_from)
    theirs, mine = asdict(model.cfg), asdict(cfg.model)
    differ = sorted(k for k in mine if k != "mode" and theirs.get(k) != mine[k])
    if differ:
        raise DsdynError(
            f"--init-from {cfg.init_from} differs from this refiner in {', '.join(differ)}; "
            "train it with the same --preset and --inputs"
        )
    if trained_with.get("planner_sha256") != planner_sha:
        raise DsdynError(
            f"--init-from {cfg.init_from} was trained on another planner than {cfg.planner}; "
            "train it on this one first"
        )
    return model.state_dict()


def _normalise(cfg: TrainRefinerConfig) -> TrainRefinerConfig:
    method = lookup(METHODS, cfg.method, "method")
    if method.scheme is None or method.refiners:
        raise DsdynError(f"--method must be a planner method without a refiner, not {cfg.method}")
    if cfg.episode_steps is not None and cfg.episode_steps < 1:
        raise DsdynError(f"--episode-steps must be at least 1 (or left out), not {cfg.episode_steps}")
    if cfg.delay < 0 or (cfg.delay > cfg.execute and scheme(method.scheme).needs_horizon_over_delay):
        raise DsdynError(f"--delay must be in 0..--execute ({cfg.execute}), not {cfg.delay}")
    load_dataset_manifest(cfg.demos)  # a clear error for a wrong --demos, before anything is written
    if cfg.eval_episodes < 0 or cfg.eval_every < 1 or cfg.save_every < 1:
        raise DsdynError("--eval-every and --save-every must be positive")
    return replace(cfg, tasks=tuple(resolve_tasks(",".join(cfg.tasks))))


def plot_curve(log_path: Path, png: Path, x: str) -> None:
    """Evaluation success against environment steps (or, for sft, gradient steps)."""
    rows = [r for r in read_log(log_path) if "success_rate" in r]
    fig, ax = pyplot().subplots(figsize=(5, 3.2))
    ax.plot([r[x] for r in rows], [r["success_rate"] for r in rows], "o-")
    ax.set(xlabel=x.replace("_", " "), ylabel="success rate", ylim=(-0.05, 1.05))
    save_figure(fig, png)
