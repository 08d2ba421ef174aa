"""An agent that runs one method in one episode: perturbation, live flow, roll-forward, execution."""

from __future__ import annotations

from collections import deque

import numpy as np

from dsdyn.flow.backends import FlowSpec
from dsdyn.flow.encode import polar_rgb_uint8
from dsdyn.flow.perturb import Perturbation
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.executor import ChunkExecutor, Schedule
from dsdyn.runtime.live_flow import LiveFlow
from dsdyn.runtime.methods import Method
from dsdyn.runtime.rollout import roll_forward


class PlannerAgent:
    """Turns observations into actions for a planner-based method; `reset` before every episode."""

    def __init__(
        self,
        method: Method,
        policy: PlannerPolicy,
        delay: int,
        horizon: int,
        perturbation: Perturbation | None = None,
    ):
        cfg = policy.cfg
        self.method, self.policy, self.delay, self.horizon = method, policy, delay, horizon
        self.perturbation = perturbation
        self.spec = FlowSpec(cfg.flow_method, cfg.flow_quality, cfg.flow_stride, cfg.flow_max_speed)
        self.flow = LiveFlow(self.spec, cfg.cameras)
        self.executor = ChunkExecutor(self._plan, Schedule(method.scheme, delay, horizon))
        self.frames = {c: deque(maxlen=cfg.flow_stride + 1) for c in cfg.cameras}
        self.last_obs: dict = {}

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
        return self.executor.act(step, obs, hold)

    def flow_images(self) -> dict[str, np.ndarray]:
        """Polar images of the latest flow (for recordings)."""
        return {c: polar_rgb_uint8(f, self.spec.max_speed) for c, f in self.last_obs.get("flow", {}).items()}
