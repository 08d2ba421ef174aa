"""Optical flow from a live camera stream, computed exactly as extract-flow computed it for training."""

from __future__ import annotations

from collections import deque

import numpy as np

from dsdyn.flow.backends import FlowSpec, make_flow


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
