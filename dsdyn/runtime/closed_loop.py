"""Closed-loop episodes: the loop eval runs for every trial, and the quick success check that
train-planner runs on fixed seeds while it trains (offline action error says little about success)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.agent import PlannerAgent
from dsdyn.runtime.methods import METHODS

Act = Callable[[dict], np.ndarray]
"""act(observation) -> the action to execute."""


def play_episode(
    env: DynBenchEnv,
    obs: dict,
    info: dict,
    act: Act,
    on_step: Callable[[dict, np.ndarray], None] | None = None,
) -> tuple[bool, bool]:
    """Run a reset episode from (obs, info) to its end; returns (success, first stage reached).
    `on_step(obs, action)` sees each observation and the action chosen for it."""
    milestone = env.task.milestone
    reached = info[milestone] >= 0.5
    while True:
        action = act(obs)
        if on_step is not None:
            on_step(obs, action)
        obs, _, terminated, truncated, info = env.step(action)
        reached = reached or info[milestone] >= 0.5
        if terminated or truncated:
            return bool(terminated), bool(reached)


@dataclass
class Lane:
    """One of several episodes stepped side by side (`play_lockstep`): its reset env, the agent that
    acts in it, and what that episode's caller sees of each step."""

    env: DynBenchEnv
    agent: PlannerAgent
    obs: dict
    info: dict
    on_step: Callable[[dict, np.ndarray], None] | None = None
    seconds: float = 0.0
    """This episode's share of the time spent: its own observing, acting and simulating, and an equal
    share of each batched perception it took part in."""


Perceive = Callable[[list[dict]], dict[str, np.ndarray]]
"""The planner's perception over a batch of observations (`PlannerPolicy.read_objects_batch`)."""


def play_lockstep(lanes: list[Lane], perceive: Perceive | None = None) -> list[tuple[bool, bool]]:
    """Run reset episodes side by side, one control step of each in turn, to their ends; returns
    (success, first stage reached) of each, in order (as `play_episode` would give each one alone).

    With `perceive` (the planner's `read_objects_batch`), the observations whose agents read the
    planner's perception at a step are read in one batch (a batch of 8-16 costs a quarter to a third as
    much a frame as one at a time on a CPU) and handed to the agents as `obs["estimate"]` (and
    `obs["keypoint_spread"]`, where read). A batch's
    estimates are not bit-identical to one frame's, so an episode's outcome depends on which episodes
    it ran beside: callers fix the groups by the episodes alone (eval: by its trial list)."""
    outcomes: list[tuple[bool, bool] | None] = [None] * len(lanes)
    reached = [lane.info[lane.env.task.milestone] >= 0.5 for lane in lanes]
    live = list(range(len(lanes)))
    while live:
        seen = {}
        for i in live:
            lane, start = lanes[i], time.perf_counter()
            seen[i] = lane.agent.observe(lane.env.steps, lane.obs)
            lane.seconds += time.perf_counter() - start
        need = [
            i for i in live if perceive is not None and lanes[i].agent.reads_images_at(lanes[i].env.steps)
        ]
        if need:
            share = hand_estimates(seen, need, perceive) / len(need)
            for i in need:
                lanes[i].seconds += share
        for i in live:
            lane, start = lanes[i], time.perf_counter()
            env = lane.env
            action = lane.agent.act_observed(env.steps, seen[i], env.gripper_cmd)
            if lane.on_step is not None:
                lane.on_step(lane.obs, action)
            lane.obs, _, terminated, truncated, info = env.step(action)
            reached[i] = reached[i] or info[env.task.milestone] >= 0.5
            if terminated or truncated:
                outcomes[i] = (bool(terminated), bool(reached[i]))
            lane.seconds += time.perf_counter() - start
        live = [i for i in live if outcomes[i] is None]
    return outcomes


def hand_estimates(seen, need: list[int], perceive: Perceive) -> float:
    """Read the observations `seen[i]` for i in `need` through `perceive` in one batch and hand each what
    was read of it (`obs["estimate"]`, and `obs["keypoint_spread"]` where read; in place in `seen`, a list
    or a dict by lane); returns the seconds it took."""
    start = time.perf_counter()
    reading = perceive([seen[i] for i in need])
    for j, i in enumerate(need):
        seen[i] = dict(seen[i], **{key: values[j] for key, values in reading.items()})
    return time.perf_counter() - start


def _agent_act(agent: PlannerAgent, env: DynBenchEnv, obs: dict) -> np.ndarray:
    return agent.act(env.steps, obs, env.gripper_cmd)


def planner_alone(variant: str) -> str:
    """The method that runs a planner of this variant by itself (no refiner), as eval names it."""
    for name, method in METHODS.items():
        if method.variant == variant and not method.refiners:
            return name
    raise ValueError(f"no method runs a {variant!r} planner alone")


def closed_loop(
    policy: PlannerPolicy, tasks: tuple[str, ...], episodes: int, seeds: int, execute: int, delay: int = 0
) -> dict[str, Any]:
    """Success and first-stage rate of the planner alone on `episodes` seeds per task (seeds,
    seeds + 1, ...), at `delay`; overall and per task."""
    method = METHODS[planner_alone(policy.cfg.variant)]
    agent = PlannerAgent(method, policy, delay, execute)
    per_task: dict[str, dict[str, float]] = {}
    for task in tasks:
        env = DynBenchEnv(task, image_size=policy.cfg.image_size, cameras=policy.cfg.cameras)
        wins = reached = 0
        for i in range(episodes):
            obs, info = env.reset(seed=seeds + i)
            agent.reset(seeds + i)
            ok, got = play_episode(env, obs, info, partial(_agent_act, agent, env))
            wins, reached = wins + ok, reached + got
        env.close()
        per_task[task] = {"success": wins / episodes, "first_stage": reached / episodes}
    return {
        "rollout_success": float(np.mean([r["success"] for r in per_task.values()])),
        "rollout_first_stage": float(np.mean([r["first_stage"] for r in per_task.values()])),
        "rollout_per_task": per_task,
    }
