"""Turning observations into planner inputs, the same way for training batches and live inference."""

from __future__ import annotations

import torch

from dsdyn.flow.encode import direct_encoding, polar_rgb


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
    if variant in ("no-flow", "base"):
        return None
    if variant == "frame-stack":
        if past is None:
            raise ValueError("the frame-stack planner needs the past frames")
        return rgb_input(past)
    if flow is None:
        raise ValueError(f"the {variant} planner needs optical flow")
    f = flow.permute(0, 1, 4, 2, 3).float()
    return direct_encoding(f, max_speed) if variant == "direct-flow" else polar_rgb(f, max_speed)
