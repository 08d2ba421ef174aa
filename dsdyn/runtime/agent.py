"""An agent that runs one method in one episode: perturbation, live flow, roll-forward, execution, and
the refiner's residual on every step."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from dsdyn.dynbench.spec import clip_action
from dsdyn.flow.backends import FlowSpec
from dsdyn.flow.encode import polar_rgb_uint8
from dsdyn.flow.perturb import Perturbation
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.executor import ChunkExecutor, Schedule
from dsdyn.runtime.live_flow import LiveFlow
from dsdyn.runtime.methods import Method
from dsdyn.runtime.rollout import roll_forward

Refiner = Callable[[dict, np.ndarray], np.ndarray]
"""refiner(observation, planned action (8,)) -> residual (8,) in env units."""


class PlannerAgent:
    """Turns observations into actions for a planner-based method; `reset` before every episode."""

    def __init__(
        self,
        method: Method,
        policy: PlannerPolicy,
        delay: int,
        horizon: int,
        perturbation: Perturbation | None = None,
        refiner: Refiner | None = None,
    ):
        cfg = policy.cfg
        self.method, self.policy, self.delay, self.horizon = method, policy, delay, horizon
        self.perturbation, self.refiner = perturbation, refiner
        self.spec = FlowSpec(cfg.flow_method, cfg.flow_quality, cfg.flow_stride, cfg.flow_max_speed)
        self.flow = LiveFlow(self.spec, cfg.cameras)
        self.executor = ChunkExecutor(self._plan, Schedule(method.scheme, delay, horizon))
        self.frames = {c: deque(maxlen=cfg.flow_stride + 1) for c in cfg.cameras}
        self.last_obs: dict = {}
        self.last_planned = np.zeros(8, np.float32)
        self.last_residual = np.zeros(8, np.float32)

    def reset(self, seed: int) -> None:
        self.policy.generator.manual_seed(seed)  # the same noise whichever worker runs the episode
        self.flow.reset()
        self.executor.reset()
        for frames in self.frames.values():
            frames.clear()

    def _plan(self, obs: dict, pending: np.ndarray) -> np.ndarray:
        if self.method.rollout:
            q, gripper = roll_forward(obs["qtarget"], float(obs["gripper_cmd"][0]), pending)
            obs = dict(obs, qtarget=q.astype(np.float32), gripper_cmd=np.array([gripper], np.float32))
        if self.method.scheme == "rtc":
            return self.policy.infer(obs, previous=pending, delay=self.delay, execute=self.horizon)["actions"]
        return self.policy.infer(obs)["actions"]

    def act(self, step: int, obs: dict, gripper_cmd: float) -> np.ndarray:
        cams = self.policy.cfg.cameras
        if self.perturbation is not None:
            obs = dict(obs, **{c: self.perturbation.apply(obs[c], step) for c in cams})
        # Only what this planner's motion stream reads: flow costs ~0.4 ms per camera and step.
        if self.policy.cfg.uses_flow:
            obs = dict(obs, flow=self.flow.update(obs))
        if self.policy.cfg.uses_past_frame:
            for c in cams:
                self.frames[c].append(obs[c])
            obs = dict(obs, past={c: self.frames[c][0] for c in cams})
        self.last_obs = obs
        hold = np.r_[np.zeros(7), gripper_cmd].astype(np.float32)
        planned = self.executor.act(step, obs, hold)
        self.last_planned = planned
        if self.refiner is None:
            return planned
        self.last_residual = np.asarray(self.refiner(obs, planned), np.float32)
        return clip_action(planned + self.last_residual).astype(np.float32)

    def flow_images(self) -> dict[str, np.ndarray]:
        """Polar images of the latest flow (for recordings)."""
        return {c: polar_rgb_uint8(f, self.spec.max_speed) for c, f in self.last_obs.get("flow", {}).items()}


def residual_shares(residuals: list[np.ndarray], bound: np.ndarray) -> dict[str, float]:
    """Share of steps whose residual stays under 80% and 95% of its bound in every dimension."""
    if not residuals:
        return {}
    worst = (np.abs(np.stack(residuals)) / bound).max(1)
    return {
        "residual_under_80": float((worst < 0.8).mean()),
        "residual_under_95": float((worst < 0.95).mean()),
    }
