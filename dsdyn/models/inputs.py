"""Turning observations into planner inputs, the same way for training batches and live inference:
images and motion streams for the image planner, object features for policies on state."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dsdyn.dynbench.tasks import TASKS
from dsdyn.models.planner.config import PROPRIO_DIM, VARIANTS

if TYPE_CHECKING:
    import torch


def rgb_input(images: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W, 3) uint8 -> (B, C, 3, H, W) float in [0, 1]."""
    return images.permute(0, 1, 4, 2, 3).float() / 255.0


def motion_input(
    variant: str, max_speed: float, flow: torch.Tensor | None = None, past: torch.Tensor | None = None
) -> torch.Tensor | None:
    """The motion stream of a variant: polar flow image (full, no-future), direct 2-channel flow
    (direct-flow), the frame `stride` steps back (frame-stack), or nothing (no-flow).

    flow: (B, C, H, W, 2) pixels per stride; past: (B, C, H, W, 3) uint8. Returns (B, C, M, H, W).
    """
    motion = VARIANTS[variant].motion
    if motion == "none":
        return None
    if motion == "past":
        if past is None:
            raise ValueError("the frame-stack planner needs the past frames")
        return rgb_input(past)
    if flow is None:
        raise ValueError(f"the {variant} planner needs optical flow")
    f = flow.permute(0, 1, 4, 2, 3).float()
    from dsdyn.flow.encode import direct_encoding, polar_rgb  # torch, which the constants here need not

    return direct_encoding(f, max_speed) if motion == "direct" else polar_rgb(f, max_speed)


# --- the state track: what a planner or refiner on state sees of the objects ---------------------
MAX_TRACKED = max(len(t.tracked) for t in TASKS.values())
"""Bodies of the task with the most (mobile_pour); fewer are zero-padded."""
MAX_CONTEXT = max(t.context_dim for t in TASKS.values())
OBJECT_DIM = PROPRIO_DIM + 10 * MAX_TRACKED + MAX_CONTEXT
"""Length of `object_features`."""


def object_features(
    qpos: np.ndarray, gripper: np.ndarray, ee_pos: np.ndarray, privileged: np.ndarray, context: np.ndarray
) -> np.ndarray:
    """(..., OBJECT_DIM) float32: what a policy on state sees at one step, beside the commanded state
    it gets separately (which a runtime may roll forward): measured joints (7), gripper opening (1),
    TCP position (3); per tracked body its position relative to the TCP (3), quaternion (4) and
    velocity (3), zero-padded to MAX_TRACKED bodies; the task's context, zero-padded to MAX_CONTEXT.

    Inputs have matching leading dims (one step or a whole episode); `context` (c,) is per episode.
    Everything is observed at the same step (nothing is rolled forward here).
    """
    lead = privileged.shape[:-1]
    bodies = privileged.reshape(*lead, -1, 10).astype(np.float32)
    if bodies.shape[-2] > MAX_TRACKED or context.shape[-1] > MAX_CONTEXT:
        raise ValueError(f"at most {MAX_TRACKED} tracked bodies and {MAX_CONTEXT} context values")
    bodies = np.concatenate([bodies[..., :3] - ee_pos[..., None, :], bodies[..., 3:]], axis=-1)
    padded = np.zeros((*lead, MAX_TRACKED, 10), np.float32)
    padded[..., : bodies.shape[-2], :] = bodies
    ctx = np.zeros((*lead, MAX_CONTEXT), np.float32)
    ctx[..., : context.shape[-1]] = context
    return np.concatenate([qpos, gripper, ee_pos, padded.reshape(*lead, -1), ctx], axis=-1, dtype=np.float32)


def measured_robot(obs: dict) -> np.ndarray:
    """(PROPRIO_DIM,) float32: the robot part of `object_features` of one observation (qpos,
    gripper, ee_pos), what a planner estimating the objects from images reads beside them."""
    missing = [k for k in ("qpos", "gripper", "ee_pos") if k not in obs]
    if missing:
        raise ValueError(
            f"this planner reads the measured robot state, but the observation has no {', '.join(missing)}"
        )
    return np.concatenate([np.asarray(obs[k], np.float32).reshape(-1) for k in ("qpos", "gripper", "ee_pos")])


def observed_objects(obs: dict) -> np.ndarray:
    """`object_features` of one runtime observation (qpos, gripper, ee_pos, privileged, context)."""
    missing = [k for k in ("qpos", "gripper", "ee_pos", "privileged", "context") if k not in obs]
    if missing:
        raise ValueError(
            f"this policy takes object state (trained with --inputs state), but the observation has no "
            f"{', '.join(missing)}; use a planner trained on images for image-only observations"
        )
    return object_features(
        *(np.asarray(obs[k], np.float32) for k in ("qpos", "gripper", "ee_pos", "privileged", "context"))
    )
