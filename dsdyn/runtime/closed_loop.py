"""Closed-loop episodes: the loop eval runs for every trial, and the quick success check that
train-planner runs on fixed seeds while it trains (offline action error says little about success)."""

from __future__ import annotations

from collections.abc import Callable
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
