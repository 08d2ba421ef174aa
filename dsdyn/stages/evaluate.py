"""eval: run a method on DynBench tasks over a sweep of inference delays; results, report, plots."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dsdyn import pretrained
from dsdyn.configs.evaluate import RUN_OPTIONS, EvalConfig, split_seeds
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import make_task, resolve_tasks
from dsdyn.errors import DsdynError
from dsdyn.flow.perturb import parse_perturbation
from dsdyn.io.artifacts import (
    MANIFEST,
    begin_output,
    sha256_file,
    write_json_atomic,
    write_manifest,
)
from dsdyn.io.checkpoints import load_planner, load_refiner, planner_folder
from dsdyn.io.planner_data import planner_exposure
from dsdyn.io.plots import read_log
from dsdyn.io.reports import summarise, write_report
from dsdyn.io.rerun_log import RerunRecorder
from dsdyn.io.video import EpisodeVideo
from dsdyn.models.exposure import AutoExposure, Exposure
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
from dsdyn.parallel import parallel_map
from dsdyn.registry import lookup
from dsdyn.runtime.agent import DarkFrameHold, HiddenTargetHold, PlannerAgent, residual_shares
from dsdyn.runtime.closed_loop import Lane, play_episode, play_lockstep
from dsdyn.runtime.executor import scheme
from dsdyn.runtime.methods import METHODS, Method
from dsdyn.runtime.planners import OpenpiPolicy, served_by_openpi
from dsdyn.runtime.rollout import PandaKinematics, roll_forward
from dsdyn.stages.common import progress

log = logging.getLogger(__name__)
EPISODES = "episodes.jsonl"


@dataclass(frozen=True)
class Trial:
    """One evaluation episode."""

    task: str
    delay: int
    index: int
    seed: int
    record: bool
    """Saved as a Rerun recording."""
    video: bool = False
    """Written as an mp4."""

    @property
    def key(self) -> str:
        return f"{self.task}/{self.delay}/{self.seed}"


def plan_trials(cfg: EvalConfig) -> list[Trial]:
    seeds = split_seeds(cfg.split, cfg.seed, cfg.episodes)
    trials = [
        Trial(task, delay, i, seeds[i], False)
        for task in cfg.tasks
        for delay in cfg.delays
        for i in range(cfg.episodes)
    ]
    # A task's videos: its first episodes at each delay in turn (N = 2 over two delays: one each).
    filmed = {
        t.key
        for task in cfg.tasks
        for t in sorted((t for t in trials if t.task == task), key=lambda t: t.index)[: cfg.video]
    }
    return [replace(t, record=n < cfg.record_rerun, video=t.key in filmed) for n, t in enumerate(trials)]


def method_of(cfg: EvalConfig) -> Method:
    """The method, its planner executed under `cfg.scheme` where one is given."""
    method = lookup(METHODS, cfg.method, "method")
    if cfg.scheme is None or cfg.scheme == method.scheme:
        return method
    if method.scheme is None:
        raise DsdynError("--scheme runs a planner method another way; the expert has no planner")
    scheme(cfg.scheme)  # a known scheme, or the valid names
    return replace(
        method,
        scheme=cfg.scheme,
        rollout=cfg.scheme == "future",
        description=f"{method.description}; executed as {cfg.scheme}",
        label=f"{method.label or cfg.method} ({cfg.scheme})",
    )


def run_name(cfg: EvalConfig) -> str:
    """What the run is called in its results and reports: METHOD, or METHOD@SCHEME."""
    return cfg.method if cfg.scheme is None else f"{cfg.method}@{cfg.scheme}"


def check_method(cfg: EvalConfig) -> Method:
    """The method, and a planner checkpoint of the variant it needs (clear errors otherwise)."""
    method = method_of(cfg)
    if method.scheme is None:
        return method
    make = f"dsdyn train-planner --variant {method.variant} --out <dir>"
    if cfg.planner is None:
        raise DsdynError(
            f"method {cfg.method} needs --planner (a {method.variant} planner; make one with `{make}`)"
        )
    if served_by_openpi(cfg.planner):  # connects once: the refusals and the chunk length
        policy = OpenpiPolicy(str(cfg.planner), method)
        policy.close()
        model = policy
    else:
        model, _ = load_planner(cfg.planner)
    if not model.cfg.serves(method.variant):
        raise DsdynError(
            f"method {cfg.method} needs a {method.variant} planner, but {cfg.planner} is "
            f"{model.cfg.variant}; make one with `{make}`"
        )
    if scheme(method.scheme).needs_horizon_over_delay and cfg.execute and max(cfg.delays) > cfg.execute:
        raise DsdynError(f"--execute {cfg.execute} is below the largest delay {max(cfg.delays)}")
    largest = max(cfg.execution(d) for d in cfg.delays)
    if largest > model.cfg.horizon:
        raise DsdynError(f"--execute {largest} exceeds the planner's chunk of {model.cfg.horizon} actions")
    perturbation = parse_perturbation(cfg.perturb) if cfg.perturb else None
    if perturbation is not None and perturbation.on_state != (model.cfg.inputs == "state"):
        reads = "object state" if model.cfg.inputs == "state" else "camera images"
        raise DsdynError(
            f"--perturb {cfg.perturb} perturbs what {cfg.planner} does not read (it reads {reads})"
        )
    if perturbation is not None and perturbation.camera not in (None, *model.cfg.cameras):
        raise DsdynError(
            f"--perturb {cfg.perturb} names a camera {cfg.planner} does not read (it reads "
            f"{', '.join(model.cfg.cameras)})"
        )
    if cfg.auto_exposure:
        if isinstance(model, OpenpiPolicy) or model.cfg.inputs == "state":
            raise DsdynError(
                f"--auto-exposure restores the light of a planner's training images, which {cfg.planner} "
                "does not hand out; use an image planner's checkpoint, in process"
            )
        exposure = _exposure(cfg)
        log.info("auto-exposure: the %s camera's grey level back to %.1f", exposure.camera, exposure.level)
    if cfg.hold_hidden_target and (isinstance(model, OpenpiPolicy) or not model.cfg.estimates_objects):
        raise DsdynError(
            f"hold_hidden_target carries the perception's estimate of the target, which {cfg.planner} "
            "does not hand out; use a planner trained with --head estimate, in process"
        )
    if method.rollout and max(cfg.delays) > model.cfg.max_shift:
        log.warning(
            "delay %d exceeds the time shifts %s was trained with (0..%d): its rolled-forward state is "
            "further ahead than any it saw",
            max(cfg.delays),
            cfg.planner,
            model.cfg.max_shift,
        )
    check_refiner(cfg, method)
    return method


def trained_mode(refiner: Path, mode: str) -> str:
    """How a refiner was trained: its model's mode, except that a train-refiner run of `--mode sft
    --expert-labels` (DAgger as it was spelt before `--mode dagger`: the same training) is dagger."""
    run = Path(refiner) / "config.json"  # a run folder's config (a model folder's has no such field)
    if mode == "sft" and run.is_file() and json.loads(run.read_text()).get("expert_labels"):
        return "dagger"
    return mode


def check_refiner(cfg: EvalConfig, method: Method) -> None:
    """A refiner exactly when the method has one, of a mode it runs, trained on this very planner."""
    if not method.refiners:
        if cfg.refiner is not None:
            raise DsdynError(f"method {cfg.method} runs no refiner; drop --refiner (or use --method dsdyn)")
        return
    modes = " or ".join(method.refiners)
    make = f"dsdyn train-refiner --mode {method.refiners[0]} --planner {cfg.planner} --out <dir>"
    if served_by_openpi(cfg.planner):
        raise DsdynError(
            f"method {cfg.method} needs a refiner trained on a planner checkpoint, not {cfg.planner}"
        )
    if cfg.refiner is None:
        raise DsdynError(f"method {cfg.method} needs --refiner (a {modes} refiner; make one with `{make}`)")
    model, trained_with = load_refiner(cfg.refiner)
    mode = trained_mode(cfg.refiner, model.cfg.mode)
    if mode not in method.refiners:
        runs = next((n for n, m in METHODS.items() if mode in m.refiners), None)
        raise DsdynError(
            f"method {cfg.method} runs a {modes} refiner, but {cfg.refiner} is {mode}"
            + (f" (evaluate it with --method {runs})" if runs else "")
        )
    planner_hash = sha256_file(planner_folder(cfg.planner) / "model.safetensors")
    if trained_with.get("planner_sha256") != planner_hash:
        raise DsdynError(
            f"{cfg.refiner} was trained on another planner ({trained_with.get('planner')}); "
            f"residuals only fit the planner they were learnt on: retrain with `{make}`"
        )


def demo_seeds(planner: Path) -> dict[tuple[str, str], set[int]]:
    """Seeds of the demonstrations a planner was trained on, per task and DynBench version (from its
    run manifest; a run started from another checkpoint with --init or on another's perception counts
    that one's demonstrations too)."""
    run = json.loads((planner_folder(planner).parent / MANIFEST).read_text())
    if run.get("schema") == pretrained.SCHEMA:  # a shipped planner keeps its seeds, not its data
        return {tuple(key.split("@")): set(seeds) for key, seeds in run["demo_seeds"].items()}
    seeds: dict[tuple[str, str], set[int]] = {}
    for inp in run["inputs"]:
        if inp.get("kind") in ("init", "perception"):
            for task, more in demo_seeds(Path(inp["path"])).items():
                seeds.setdefault(task, set()).update(more)
            continue
        flow = json.loads((Path(inp["path"]) / MANIFEST).read_text())
        for e in flow["episodes"]:
            seeds.setdefault((e["task"], e.get("dynbench", "v0")), set()).add(e["seed"])
    return seeds


def check_seeds(cfg: EvalConfig, trials: list[Trial]) -> None:
    if cfg.planner is None or served_by_openpi(cfg.planner):
        return  # a served policy's training data is its own business
    if not (planner_folder(cfg.planner).parent / MANIFEST).exists():
        return
    used = demo_seeds(cfg.planner)
    tasks = {t.task: make_task(t.task) for t in trials}
    clash = sorted(
        {t.seed for t in trials if t.seed in used.get((tasks[t.task].name, tasks[t.task].version), ())}
    )
    if clash:
        raise DsdynError(f"evaluation seeds {clash[:5]} were used for demonstrations; pick another --seed")


_worker: dict[Any, Any] = {}
"""What a process keeps between its episodes: policies by (checkpoint, device), envs by (task, size)."""


def _policy(cfg: EvalConfig) -> PlannerPolicy | OpenpiPolicy:
    if served_by_openpi(cfg.planner):  # one connection per worker
        key = ("policy", str(cfg.planner))
        if key not in _worker:
            _worker[key] = OpenpiPolicy(str(cfg.planner), method_of(cfg))
        return _worker[key]
    key = ("policy", str(Path(cfg.planner).resolve()), cfg.device)
    if key not in _worker:
        torch.set_num_threads(1)  # batch-1 inference stalls with more threads beside other work
        _worker[key] = PlannerPolicy(*load_planner(cfg.planner, cfg.device), device=cfg.device)
    return _worker[key]


def _exposure(cfg: EvalConfig) -> Exposure:
    """The light of the planner's training images (measured once per process where its checkpoint
    does not keep it)."""
    key = ("exposure", str(Path(cfg.planner).resolve()))
    if key not in _worker:
        policy = _policy(cfg)
        _worker[key] = planner_exposure(Path(cfg.planner), policy.cfg, policy.normalizer.exposure)
    return _worker[key]


def _refiner(cfg: EvalConfig) -> RefinerPolicy:
    key = ("refiner", str(Path(cfg.refiner).resolve()), cfg.device)
    if key not in _worker:
        model = load_refiner(cfg.refiner, cfg.device)[0]
        perception = _policy(cfg).estimate_objects if model.cfg.inputs == "estimate" else None
        _worker[key] = RefinerPolicy(model, device=cfg.device, perception=perception)
    return _worker[key]


def _env(
    task: str, size: int, cameras: tuple[str, ...], speed_scale: float, slot: int = 0, masks: bool = False
) -> DynBenchEnv:
    """The worker's environment of a task (rendering only the cameras the policy reads, and the target's
    pixels with `masks`); `slot`: which of the episodes stepped side by side it is."""
    key = ("env", task, size, cameras, speed_scale, slot, masks)
    if key not in _worker:
        for other in [k for k in _worker if k[0] == "env" and k[1] != task]:
            _worker.pop(other).close()  # one task's envs at a time: `lockstep` of them, not nine times that
        _worker[key] = DynBenchEnv(
            task, image_size=size, cameras=cameras, speed_scale=speed_scale, target_masks=masks
        )
    return _worker[key]


def trial_groups(trials: list[Trial], size: int) -> list[tuple[Trial, ...]]:
    """The episodes eval steps side by side: consecutive trials of one task and delay (they plan at the
    same steps), in groups of at most `size`, as even as they divide. Fixed by the trial list alone,
    so results depend neither on --workers nor on where a resumed run stopped."""
    runs: dict[tuple[str, int], list[Trial]] = {}
    for t in trials:
        runs.setdefault((t.task, t.delay), []).append(t)
    groups = []
    for run in runs.values():
        n = -(-len(run) // max(1, size))
        groups += [tuple(run[i::n]) for i in range(n)]
    return groups


@dataclass
class _Episode:
    """One trial under way: its env, agent and recorders, and the residuals it applied."""

    trial: Trial
    env: DynBenchEnv
    agent: PlannerAgent | None
    expert: Any
    cameras: tuple[str, ...]
    recorder: RerunRecorder | None
    video: EpisodeVideo | None
    residuals: list[np.ndarray]


def _begin(trial: Trial, cfg: EvalConfig, out: str, slot: int) -> tuple[_Episode, dict, dict]:
    """A trial's episode, reset; and its first observation and info."""
    method = method_of(cfg)
    planner = None if method.scheme is None else _policy(cfg).cfg
    size, cameras = (64, ()) if planner is None else (planner.image_size, planner.cameras)
    if trial.video and not cameras:  # a policy that reads no camera is filmed all the same
        cameras = ("front", "wrist")
    perturbation = parse_perturbation(cfg.perturb, trial.seed) if cfg.perturb else None
    masks = perturbation is not None and perturbation.needs_target_mask
    env = _env(trial.task, size, cameras, cfg.speed_scale, slot, masks)
    obs, info = env.reset(seed=trial.seed)
    agent = expert = None
    if method.scheme is None:
        expert = env.expert()
    else:
        refiner = _refiner(cfg).with_own_episode() if method.refiners else None
        policy = _policy(cfg)
        if isinstance(policy, PlannerPolicy):
            policy = policy.with_own_noise()
        hold = DarkFrameHold(policy.cfg.cameras) if cfg.hold_dark_frames else None
        exposure = AutoExposure(_exposure(cfg), policy.cfg.cameras) if cfg.auto_exposure else None
        hidden = HiddenTargetHold(policy.cfg.cameras) if cfg.hold_hidden_target else None
        agent = PlannerAgent(
            method,
            policy,
            trial.delay,
            cfg.execution(trial.delay),
            perturbation,
            refiner,
            hold,
            hidden=hidden,
            exposure=exposure,
        )
        agent.reset(trial.seed)
    name = f"{trial.task}_d{trial.delay}_{trial.seed}"
    recorder = RerunRecorder(Path(out) / "rerun" / f"{name}.rrd", "dsdyn-eval") if trial.record else None
    video = EpisodeVideo(Path(out) / "videos" / f"{name}.mp4") if trial.video else None
    return _Episode(trial, env, agent, expert, cameras, recorder, video, []), obs, info


def _on_step(ep: _Episode, caption: str) -> Callable[[dict, np.ndarray], None]:
    """What an episode records of each step (the observation and the action chosen for it)."""
    env, agent = ep.env, ep.agent

    def on_step(o: dict, action: np.ndarray) -> None:
        if ep.recorder is not None:
            _log_step(ep.recorder, env, o, action, agent)
        if ep.video is not None:
            seen = agent.last_obs if agent is not None else o  # what the policy read (--perturb applied)
            flows = agent.flow_images() if agent is not None else {}
            panels = {c: seen.get(c, o[c]) for c in ep.cameras} | {
                f"flow {c}": flows[c] for c in ep.cameras if c in flows
            }
            ep.video.add(panels, f"{caption} | {env.steps / 30:.1f} s")
        if agent is not None and agent.refiner is not None:
            ep.residuals.append(agent.last_residual)

    return on_step


def run_trials(args: tuple[tuple[Trial, ...], EvalConfig, str]) -> list[dict[str, Any]]:
    """A group of episodes of the method (`trial_groups`), stepped side by side with the planner's
    perception read in one batch a step (`play_lockstep`); returns their result rows."""
    trials, cfg, out = args
    started = [_begin(t, cfg, out, slot) for slot, t in enumerate(trials)]
    episodes = [ep for ep, _, _ in started]
    try:
        if episodes[0].agent is None:  # the expert: one episode after another
            outcomes, seconds = [], []
            for ep, obs, info in started:
                start = time.perf_counter()
                act = partial(_expert_act, ep)
                outcomes.append(play_episode(ep.env, obs, info, act, _on_step(ep, _caption(cfg, ep.trial))))
                seconds.append(time.perf_counter() - start)
        else:
            lanes = [
                Lane(ep.env, ep.agent, obs, info, _on_step(ep, _caption(cfg, ep.trial)))
                for ep, obs, info in started
            ]
            policy = _policy(cfg)
            lockstep = isinstance(policy, PlannerPolicy) and policy.cfg.estimates_objects
            perceive = (
                partial(policy.read_objects_batch, spreads=cfg.hold_hidden_target) if lockstep else None
            )
            outcomes = play_lockstep(lanes, perceive)
            seconds = [lane.seconds for lane in lanes]
    except BaseException:
        for ep in episodes:
            if ep.video is not None:
                ep.video.abandon()
        raise
    return [_finish(ep, cfg, *o, s) for ep, o, s in zip(episodes, outcomes, seconds)]


def _expert_act(ep: _Episode, obs: dict) -> np.ndarray:
    return ep.env.expert_action(ep.expert)


def _caption(cfg: EvalConfig, trial: Trial) -> str:
    return f"{run_name(cfg)} | {trial.task} | d = {trial.delay}, K = {cfg.execution(trial.delay)}"


def _finish(ep: _Episode, cfg: EvalConfig, terminated: bool, reached: bool, seconds: float) -> dict[str, Any]:
    """An episode's result row, its recordings closed."""
    trial, env, agent = ep.trial, ep.env, ep.agent
    if ep.recorder is not None:
        ep.recorder.finish(terminated)
    if ep.video is not None:
        ep.video.finish("success" if terminated else "failed" + (" (first stage reached)" if reached else ""))
    return {
        "key": trial.key,
        "task": trial.task,
        "delay": trial.delay,
        "seed": trial.seed,
        "success": bool(terminated),
        "milestone": bool(reached),
        "steps": env.steps,
        "time_to_success_s": env.steps / 30 if terminated else None,
        "holds": agent.executor.holds if agent else 0,
        "chunks": agent.executor.chunks if agent else 0,
        "seconds": seconds,
        **({"frames_held": agent.hold.frames_held} if agent is not None and agent.hold is not None else {}),
        **(
            {"frames_exposed": agent.exposure.frames_corrected}
            if agent is not None and agent.exposure is not None
            else {}
        ),
        **(
            {"readings": agent.hidden.readings, "readings_held": agent.hidden.readings_held}
            if agent is not None and agent.hidden is not None
            else {}
        ),
        **(residual_shares(ep.residuals, _refiner(cfg).cfg.bound.numpy()) if ep.residuals else {}),
    }


def _log_step(
    recorder: RerunRecorder, env: DynBenchEnv, obs: dict, action: np.ndarray, agent: PlannerAgent | None
):
    """Cameras, flow images, the latest chunk, the executed action and the residual; the 3D scene with
    the TCP path of the queued actions."""
    images = {f"camera/{c}": obs[c] for c in ("front", "wrist") if c in obs}
    scalars = {"action/joint_delta": action[:7], "action/gripper": action[7:]}
    path = None
    if agent is not None:
        images.update({f"flow/{c}": image for c, image in agent.flow_images().items()})
        if agent.executor.last_chunk is not None:
            scalars["plan/joint_delta"] = agent.executor.last_chunk[:, :7].mean(1)
        if agent.refiner is not None:
            scalars["action/residual"] = agent.last_residual
        # this step's action (already taken from the queue), then those queued after it
        path = _tcp_path(obs, np.vstack([action[None], agent.executor.queue.queued(env.steps + 1)]))
    recorder.log(env.steps, images, scalars)
    recorder.log_scene(env.steps, env.model, env.sim.data, path)


def _tcp_path(obs: dict, actions: np.ndarray) -> np.ndarray:
    """(n + 1, 3): where the TCP is commanded now and after each of `actions` (forward kinematics of
    the commanded joint targets rolled forward, as the runtime rolls the state forward)."""
    q, gripper = obs["qtarget"], float(obs["gripper_cmd"][0])
    targets = [q]
    for a in actions:
        q, gripper = roll_forward(q, gripper, a[None])
        targets.append(q)
    kinematics = _worker.setdefault("kinematics", PandaKinematics())
    return kinematics.tcp(np.array(targets))[0].numpy()


def run(cfg: EvalConfig) -> Path:
    """Evaluate; returns the output folder (results.json, report.md, plots, episodes.jsonl)."""
    cfg = _normalise(cfg)
    method = check_method(cfg)
    trials = plan_trials(cfg)
    check_seeds(cfg, trials)
    out = Path(cfg.out)
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="evaluation")
    done = _load_done(out / EPISODES) if cfg.resume else {}
    # Rewrite the log with only the complete rows, so a line torn by a kill is not appended to.
    (out / EPISODES).write_text("".join(json.dumps(r) + "\n" for r in done.values()))
    # a group with an episode left to run runs whole, so that its episodes run beside the same ones
    todo = [g for g in trial_groups(trials, cfg.lockstep) if any(t.key not in done for t in g)]
    work = [(g, cfg, str(out)) for g in todo]
    rows = dict(done)
    threads = torch.get_num_threads()  # in-process episodes run the policy on one thread
    try:
        with open(out / EPISODES, "a") as log_file:
            results = parallel_map(run_trials, work, cfg.workers)
            with progress() as bar:  # episodes, with the running success of those this run played
                label, played, wins = f"eval {run_name(cfg)}", 0, 0
                task = bar.add_task(label, total=len(trials), completed=len(trials) - sum(map(len, todo)))
                for group in results:
                    for row in group:
                        if row["key"] not in rows:
                            rows[row["key"]] = row
                            log_file.write(json.dumps(row) + "\n")
                    log_file.flush()
                    played, wins = played + len(group), wins + sum(bool(r["success"]) for r in group)
                    bar.update(task, advance=len(group), description=f"{label}: {wins}/{played} succeeded")
    finally:
        torch.set_num_threads(threads)
    ordered = [rows[t.key] for t in trials]
    weights = {  # the weights evaluated, by hash: what pairs two runs on the same policy
        name: sha256_file(planner_folder(path) / "model.safetensors")
        for name, path in (("planner", cfg.planner), ("refiner", cfg.refiner))
        if path and not served_by_openpi(path)
    }
    results = {
        "schema": "dsdyn.eval/1",
        "method": run_name(cfg),
        "description": method.description,
        "planner": str(cfg.planner) if cfg.planner else None,
        "refiner": str(cfg.refiner) if cfg.refiner else None,
        "planner_sha256": weights.get("planner"),
        "refiner_sha256": weights.get("refiner"),
        "dynbench": sorted({make_task(t).version for t in cfg.tasks}),
        "split": cfg.split,
        "execute": cfg.execute,
        "speed_scale": cfg.speed_scale,
        "perturb": cfg.perturb,
        "auto_exposure": cfg.auto_exposure,
        "summary": summarise(ordered),
        "episodes": ordered,
    }
    write_json_atomic(out / "results.json", results)
    write_report([results], out)
    write_manifest(out, "dsdyn.eval-run/1", "eval", settings, cfg.seed, inputs=weights)
    return out


def _normalise(cfg: EvalConfig) -> EvalConfig:
    if cfg.episodes < 1 or cfg.lockstep < 1:
        raise DsdynError("--episodes and --lockstep must be at least 1")
    if cfg.video < 0 or cfg.record_rerun < 0:
        raise DsdynError("--video and --record-rerun take a number of episodes, 0 or more")
    if cfg.execute < 0 or not 0.0 < cfg.speed_scale <= 5.0:
        raise DsdynError("--execute must be 0 (max(delay, 1)) or more, --speed-scale in (0, 5]")
    if not cfg.delays or any(d < 0 for d in cfg.delays):
        raise DsdynError("--delay needs one or more non-negative integers")
    if cfg.perturb:
        parse_perturbation(cfg.perturb)  # a bad spec fails here, not inside a worker
    try:
        split_seeds(cfg.split, cfg.seed, cfg.episodes)
    except ValueError as exc:
        raise DsdynError(str(exc)) from None
    return replace(cfg, tasks=tuple(resolve_tasks(",".join(cfg.tasks))))


def _load_done(path: Path) -> dict[str, dict]:
    """Finished episodes of an interrupted run (a torn last line is ignored)."""
    return {row["key"]: row for row in read_log(path)} if path.exists() else {}
