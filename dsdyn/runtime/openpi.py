"""openpi's observation keys, both ways: how a DynBench observation becomes a request to a policy
served by openpi (`OpenpiMapping.request`, for `OpenpiPolicy`), and how a request from an openpi
client becomes the observation our planner server answers (`OpenpiMapping.observation`), with the
motion stream a client does not compute (`ClientStream`)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dsdyn.flow.backends import FlowSpec, make_flow
from dsdyn.models.planner import PlannerConfig

PREVIOUS = "_previous"
"""Suffix of a request key holding that camera's frame `flow_stride` control steps back."""
GAP = "steps_since_previous"
"""Request key: control steps since the connection's previous request (default: the flow stride)."""


def _resized(image: np.ndarray, size: int) -> np.ndarray:
    if image.ndim == 3 and image.dtype == np.uint8 and image.shape[:2] != (size, size):
        return cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return image  # the right size, or wrong in a way check_obs names


@dataclass(frozen=True)
class OpenpiMapping:
    """How a DynBench observation becomes a request to a policy served by openpi, and its reply an
    action chunk. The defaults follow openpi's LIBERO example (`examples/libero/main.py`): the cameras
    under `observation/image` and `observation/wrist_image`, resized to 224 x 224 uint8, the robot
    state under `observation/state` and the instruction under `prompt`. The state is the commanded
    joint targets and gripper command (8), rolled forward by the runtime where the scheme does so.
    The reply's `actions` (H, >= 8) must be in DynBench's action space (7 joint-target deltas, then
    the gripper); extra columns are dropped."""

    images: tuple[tuple[str, str], ...] = (
        ("observation/image", "front"),
        ("observation/wrist_image", "wrist"),
    )
    """(request key, DynBench camera) pairs."""
    state: str = "observation/state"
    prompt: str = "prompt"
    image_size: int = 224
    """Side of the images the served policy takes (DynBench renders `render_size`; resized here)."""
    render_size: int = 64

    def request(self, obs: dict) -> dict:
        """The served policy's observation for one DynBench observation."""
        size = (self.image_size, self.image_size)
        out = {
            key: obs[camera] if obs[camera].shape[:2] == size else cv2.resize(obs[camera], size)
            for key, camera in self.images
        }
        out[self.state] = np.concatenate([obs["qtarget"], obs["gripper_cmd"]]).astype(np.float32)
        out[self.prompt] = obs["instruction"]
        return out

    def chunk(self, reply) -> np.ndarray:
        """The (H, 8) chunk of a reply; ValueError naming what is wrong with it."""
        if isinstance(reply, str):  # openpi's server answers a failure with its traceback, as text
            raise RuntimeError(f"openpi server: {reply.strip().splitlines()[-1] if reply.strip() else reply}")
        actions = np.asarray(reply.get("actions") if isinstance(reply, dict) else None)
        if actions.ndim != 2 or actions.shape[1] < 8 or actions.dtype.kind not in "fiu":
            raise ValueError(
                f"the served policy must reply {{'actions': (H, 8 or more) numbers}}, not {actions.shape}"
            )
        actions = actions[:, :8].astype(np.float32)
        if not np.all(np.isfinite(actions)):
            raise FloatingPointError("the served policy replied non-finite actions")
        return actions

    def observation(self, request: dict, size: int) -> dict:
        """An openpi client's request as a DynBench observation with images of `size` px: the
        cameras' keys resized (area interpolation), a camera's key + `_previous` (its frame
        `flow_stride` steps back) as `past`, the state split into `qtarget` and `gripper_cmd`, the
        prompt as `instruction`. Keys already in DynBench's names pass through and win (a dsdyn
        planner with an estimate head also reads `qpos`, `gripper` and `ee_pos`, sent under them)."""
        obs = dict(request)
        for key, camera in self.images:
            if key in request and camera not in request:
                obs[camera] = _resized(np.asarray(request[key]), size)
            if key + PREVIOUS in request and camera not in obs.get("past", {}):
                obs["past"] = {
                    **obs.get("past", {}),
                    camera: _resized(np.asarray(request[key + PREVIOUS]), size),
                }
        if self.state in request and "qtarget" not in request:
            state = np.asarray(request[self.state], np.float32).reshape(-1)
            if state.shape != (8,):
                raise ValueError(
                    f"{self.state} must hold 8 numbers (the 7 commanded joint targets, then the gripper "
                    f"command), not {state.size}"
                )
            obs["qtarget"], obs["gripper_cmd"] = state[:7], state[7:]
        if self.prompt in request and "instruction" not in request:
            obs["instruction"] = request[self.prompt]
        return obs


class ClientStream:
    """One client connection's view of a planner with a motion stream: its requests as DynBench
    observations (`OpenpiMapping.observation`) with the optical flow and the past frame the planner
    reads, when the request lacks them, computed here as extract-flow computed them for training.

    The frame `flow_stride` steps back comes from the request (`past`, or a camera key + `_previous`)
    or else from this connection's previous request, whose flow is scaled by stride / gap (gap: the
    request's `steps_since_previous`, the stride unless told; constant motion over the gap assumed).
    The first request of a connection, or one with `reset` true (a new episode), has no previous frame:
    zero flow, and the current frame as the past one, as at the start of an episode in eval."""

    def __init__(self, cfg: PlannerConfig, mapping: OpenpiMapping | None = None):
        self.cfg, self.mapping = cfg, mapping or OpenpiMapping()
        spec = FlowSpec(cfg.flow_method, cfg.flow_quality, cfg.flow_stride, cfg.flow_max_speed)
        self.backend = make_flow(spec) if cfg.uses_flow else None
        self.last: dict[str, np.ndarray] | None = None

    def observation(self, request: dict) -> dict:
        cfg = self.cfg
        obs = self.mapping.observation(request, cfg.image_size)
        if request.get("reset"):
            self.last = None
        if any(not isinstance(obs.get(c), np.ndarray) for c in cfg.cameras):
            return obs  # check_obs names the camera missing
        wants_flow = cfg.uses_flow and "flow" not in obs
        if wants_flow or (cfg.uses_past_frame and "past" not in obs):
            past, scale = self._past(obs, request)
            if wants_flow:
                obs["flow"] = {c: self._flow(past.get(c), obs[c], scale) for c in cfg.cameras}
            obs.setdefault("past", {c: past.get(c, obs[c]) for c in cfg.cameras})
        self.last = {c: obs[c] for c in cfg.cameras}
        return obs

    def _past(self, obs: dict, request: dict) -> tuple[dict, float]:
        """The frames `flow_stride` steps back (by camera; absent where unknown) and the factor that
        turns flow between them and now into flow over the stride."""
        if isinstance(obs.get("past"), dict):
            return obs["past"], 1.0
        if self.last is None:
            return {}, 1.0
        gap = request.get(GAP, self.cfg.flow_stride)
        if isinstance(gap, bool) or not isinstance(gap, (int, np.integer)) or gap < 1:
            raise ValueError(f"{GAP} must be a whole number of control steps >= 1, not {gap!r}")
        return self.last, self.cfg.flow_stride / int(gap)

    def _flow(self, past: np.ndarray | None, now: np.ndarray, scale: float) -> np.ndarray:
        size = self.cfg.image_size
        for name, frame in (("the image", now), ("the previous frame", past)):
            if frame is not None and (frame.shape != (size, size, 3) or frame.dtype != np.uint8):
                raise ValueError(
                    f"{name} must be uint8 of shape ({size}, {size}, 3), got {frame.dtype} {frame.shape}"
                )
        if past is None:
            return np.zeros((size, size, 2), np.float32)
        return scale * self.backend(past, now)
