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
from functools import partial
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
from dsdyn.runtime.closed_loop import hand_estimates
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

    def reads_images_at(self, step: int) -> bool:
        return False  # no planner, no perception to read in a batch

    def observe(self, step: int, obs: dict) -> dict:
        return obs

    def act(self, step: int, obs: dict, gripper_cmd: float) -> np.ndarray:
        return self.act_observed(step, obs, gripper_cmd)

    def act_observed(self, step: int, obs: dict, gripper_cmd: float) -> np.ndarray:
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


class _Lane:
    """One episode of `RefinerRun.play`: its environment, agent, refiner, the expert beside it and the
    rows it adds. A step is `observe`, then `act` (the refiner decides; a decision ends the previous
    one's row), then `step` (the environment). Its rows go straight to the online buffer when it runs
    alone (sampled as soon as they are stepped); beside others, to a buffer of its own until it ends,
    so that the online buffer's rows stay in episode order."""

    def __init__(self, run: RefinerRun, env: DynBenchEnv, seed: int, train: bool, alone: bool):
        cfg, rlpd = run.cfg, run.cfg.rlpd
        explores = train and not cfg.supervised  # DAgger acts as it will run
        noise = rlpd.exploration_noise if rlpd.algorithm == "td3" and explores else None
        # The same per-step policy as eval and deploy, sampling while training.
        self.actor = RefinerPolicy(
            run.model,
            cfg.device,
            run.act_generator if explores else None,
            noise,
            rlpd.exploration_hold,
            run.perception,
        )
        self.agent = run.agent(self.actor)
        self.env, self.train, self.planned = env, train, run.policy is not None
        self.obs, diag = env.reset(seed=seed)
        self.agent.reset(seed)
        self.shaped = Shaping(env.task, cfg.shaping, rlpd.discount, diag, cfg.shaping_terms)
        self.teacher = ExpertLabels(env, run.model) if train and cfg.expert_labels else None
        if train:
            self.rows = run.online if alone else ReplayBuffer(env.time_limit + 2, *run.online.shapes)
            self.first_row = self.rows.size
        self.residuals: list[np.ndarray] = []
        self.info: dict[str, float] = {}
        """The latest update's losses while this episode ran."""
        self.at: int | None = None
        """The run's environment steps after this episode's latest step (None before its first)."""
        self.started = self.finished = self.terminated = self.truncated = False

    def reads_images(self) -> bool:
        return self.agent.reads_images_at(self.env.steps)

    def observe(self) -> dict:
        return self.agent.observe(self.env.steps, self.obs)

    def act(self, seen: dict) -> bool:
        """The action for this step (`seen` is `observe`'s, with the perception's estimate where the
        caller read it); whether it followed a step of this episode (when updates may be due)."""
        actor = self.actor
        self.action = self.agent.act_observed(self.env.steps, seen, self.env.gripper_cmd)
        if not self.started:
            self.started = True
            if self.train:
                self.rows.start(*actor.last[:3])
            self.u = actor.last[3]  # the refiner's latest decision, held until its next (act_every steps)
            return False
        if self.train and actor.decided:  # a decision ends the previous one's row
            label = self.teacher.row() if self.teacher is not None else None
            self.rows.step(self.u, self.shaped.reward(), False, *actor.last[:3], label=label)
            self.u = actor.last[3]
        return True

    def step(self) -> bool:
        """Take the action in the environment (or end an episode its time limit cut); whether it did."""
        if self.truncated:
            self.finished = True
            return False
        if self.planned:
            self.residuals.append(self.agent.last_residual)
        if self.teacher is not None:
            self.teacher.observe(self.agent.last_planned if self.planned else None)
        self.obs, _, self.terminated, self.truncated, diag = self.env.step(self.action)
        self.shaped.step(diag)
        if self.terminated:
            self.finished = True
            if self.train:
                images, state = self.actor.inputs(self.agent.observe(self.env.steps, self.obs))
                label = self.teacher.row() if self.teacher is not None else None
                reward = 1.0 + self.shaped.reward()
                self.rows.step(self.u, reward, True, images, state, np.zeros(8, np.float32), label=label)
        return True

    def commit(self, online: ReplayBuffer, success_labels: bool) -> None:
        """A finished training episode's rows into the online buffer (filtered BC's labels with them)."""
        if self.terminated and success_labels:  # filtered BC: what worked is a label
            self.rows.label_episode(self.first_row)
        if self.rows is not online:
            online.extend(self.rows)

    def result(self) -> dict[str, Any]:
        bound = self.actor.cfg.bound.numpy()
        return {
            "success": bool(self.terminated),
            "steps": self.env.steps,
            **residual_shares(self.residuals, bound),
            **(self.teacher.stats() if self.teacher is not None else {}),
            **self.info,
        }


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
        self.envs: dict[str, list[DynBenchEnv]] = {}
        self.seconds = {"env": 0.0, "update": 0.0, "eval": 0.0}
        """Wall time of acting in training episodes, of updates, and of evaluation episodes."""
        self.perception = policy.estimate_objects if cfg.model.inputs == "estimate" else None

    def env(self, task: str, k: int = 0) -> DynBenchEnv:
        """The k-th environment of a task (one for each of its episodes stepped side by side)."""
        envs = self.envs.setdefault(task, [])
        while len(envs) <= k:
            size = self.policy.cfg.image_size if self.policy is not None else 64
            cameras = tuple(
                dict.fromkeys(self.cfg.model.cameras + (self.policy.cfg.cameras if self.policy else ()))
            )
            env = DynBenchEnv(task, image_size=size, cameras=cameras, time_limit=self.cfg.episode_steps)
            envs.append(env)
        return envs[k]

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
        """One episode by itself (`play`); its result row."""
        return self.play([(task, seed)], train)[0]

    def play(self, episodes: list[tuple[str, int]], train: bool) -> list[dict[str, Any]]:
        """Episodes (task, seed) stepped side by side, one control step of each in turn, the planner's
        perception read in one batch for those that read it at a step (as `eval --lockstep` does); while
        training, every step counts towards the update schedule and every episode's rows go to the
        online buffer. Returns each episode's result row, in order.

        An update round is due when a step that is followed by another action brings the environment
        steps to a multiple of update_every (past learning_starts); the rounds due at a step are run
        once every episode has acted at it, so one episode alone trains exactly as before lockstep."""
        self.model.eval()
        per_task: dict[str, int] = {}
        lanes = []
        for task, seed in episodes:
            k = per_task[task] = per_task.get(task, -1) + 1
            lanes.append(_Lane(self, self.env(task, k), seed, train, alone=len(episodes) == 1))
        policy = self.policy
        batched = policy is not None and policy.cfg.estimates_objects
        perceive = partial(policy.read_objects_batch, spreads=False) if batched else None
        info: dict[str, float] = {}
        tick, live = time.perf_counter(), lanes
        while live:
            seen = [lane.observe() for lane in live]
            need = [i for i, lane in enumerate(live) if perceive is not None and lane.reads_images()]
            if need:
                hand_estimates(seen, need, perceive)
            due = sum(lane.act(obs) and self._update_due(lane.at) for lane, obs in zip(live, seen))
            if train and due:
                self.seconds["env"] += time.perf_counter() - tick
                for _ in range(due):
                    info = self.update()
                for lane in live:
                    lane.info = info
                self.model.eval()
                tick = time.perf_counter()
            for lane in live:
                if lane.step() and train:
                    self.env_steps += 1
                    lane.at = self.env_steps
            for lane in live:
                if lane.finished and train:
                    lane.commit(self.online, self.cfg.success_labels)
                    self.episodes += 1
            live = [lane for lane in live if not lane.finished]
        self.seconds["env" if train else "eval"] += time.perf_counter() - tick
        return [lane.result() for lane in lanes]

    def _update_due(self, steps: int | None) -> bool:
        cfg = self.cfg
        return steps is not None and steps >= cfg.learning_starts and steps % cfg.update_every == 0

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
        cfg = self.cfg
        episodes = [(task, EVAL_SEEDS + i) for task in cfg.tasks for i in range(cfg.eval_episodes)]
        waves = [episodes[i : i + cfg.lockstep] for i in range(0, len(episodes), cfg.lockstep)]
        rows = [row for wave in waves for row in self.play(wave, train=False)]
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
            numbers = range(run_.episodes, run_.episodes + cfg.lockstep)
            seeds = REFINER_SEED_BASE + cfg.seed * 100_000
            episodes = [(cfg.tasks[i % len(cfg.tasks)], seeds + i) for i in numbers]
            before = run_.env_steps
            row = run_.play(episodes, train=True)[-1]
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
    if cfg.lockstep < 1:
        raise DsdynError(f"--lockstep must be at least 1 (1: one episode at a time), not {cfg.lockstep}")
    return replace(cfg, tasks=tuple(resolve_tasks(",".join(cfg.tasks))))


def plot_curve(log_path: Path, png: Path, x: str) -> None:
    """Evaluation success against environment steps (or, for sft, gradient steps)."""
    rows = [r for r in read_log(log_path) if "success_rate" in r]
    fig, ax = pyplot().subplots(figsize=(5, 3.2))
    ax.plot([r[x] for r in rows], [r["success_rate"] for r in rows], "o-")
    ax.set(xlabel=x.replace("_", " "), ylabel="success rate", ylim=(-0.05, 1.05))
    save_figure(fig, png)
