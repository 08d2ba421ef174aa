"""Optical flow from a live camera stream, computed exactly as extract-flow computed it for training,
and the planner's other run-time inputs (`PlannerInputs`)."""

from __future__ import annotations

from collections import deque

import numpy as np

from dsdyn.flow.backends import FlowSpec, make_flow
from dsdyn.runtime.rollout import roll_forward


class LiveFlow:
    """Keeps the last `stride` frames per camera; `update` returns flow between t - stride and t
    (zero until the history is full), with the backend and stride of `spec`."""

    def __init__(self, spec: FlowSpec, cameras: tuple[str, ...]):
        self.spec, self.cameras = spec, cameras
        self.backend = make_flow(spec)
        self.reset()

    def reset(self) -> None:
        self.history = {c: deque(maxlen=self.spec.stride + 1) for c in self.cameras}

    def update(self, obs: dict) -> dict[str, np.ndarray]:
        flows = {}
        for cam in self.cameras:
            frames = self.history[cam]
            frames.append(self.backend.gray(obs[cam]))
            if len(frames) <= self.spec.stride:
                flows[cam] = np.zeros((*obs[cam].shape[:2], 2), np.float32)
            else:
                flows[cam] = self.backend.flow_gray(frames[0], frames[-1])
        return flows


class PlannerInputs:
    """What a planner reads beyond the current images, prepared one way for eval, deploy and profile:
    its motion stream (the live optical flow, or the frame `flow_stride` steps back, whichever the
    variant reads; nothing otherwise) added at every control step by `observe`, and the commanded
    state rolled forward over the actions still to run by `for_planner`."""

    def __init__(self, cfg):
        self.cfg = cfg
        spec = FlowSpec(cfg.flow_method, cfg.flow_quality, cfg.flow_stride, cfg.flow_max_speed)
        self.flow = LiveFlow(spec, cfg.cameras)
        self.frames = {c: deque(maxlen=cfg.flow_stride + 1) for c in cfg.cameras}

    def reset(self) -> None:
        self.flow.reset()
        for frames in self.frames.values():
            frames.clear()

    def observe(self, obs: dict) -> dict:
        """`obs` with the motion stream this planner reads (flow costs ~0.4 ms per camera and step)."""
        if self.cfg.uses_flow:
            obs = dict(obs, flow=self.flow.update(obs))
        if self.cfg.uses_past_frame:
            for c in self.cfg.cameras:
                self.frames[c].append(obs[c])
            obs = dict(obs, past={c: self.frames[c][0] for c in self.cfg.cameras})
        return obs

    @staticmethod
    def for_planner(obs: dict, pending: np.ndarray | None) -> dict:
        """`obs` with its commanded state rolled forward through `pending` (n, 8), when given, and
        `shift`, the n steps it was rolled through (a planner trained with `shift_input` reads it)."""
        if pending is None or not len(pending):
            return obs
        q, gripper = roll_forward(obs["qtarget"], float(obs["gripper_cmd"][0]), pending)
        return dict(
            obs, qtarget=q.astype(np.float32), gripper_cmd=np.array([gripper], np.float32), shift=len(pending)
        )
