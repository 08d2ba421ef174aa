"""Image augmentation shared by the planner and refiner trainers: DrQ-style random shifts."""

from __future__ import annotations

import torch


def draw_shifts(count: int, pad: int, generator: torch.Generator, device) -> torch.Tensor:
    """Integer pixel offsets (count, 2) (rows, columns), each in [-pad, pad]."""
    return torch.randint(-pad, pad + 1, (count, 2), generator=generator, device=device)


def shift_images(images: torch.Tensor, offsets: torch.Tensor, channels_last: bool = True) -> torch.Tensor:
    """Shift each image of (B, n, S, S, ch) (or (B, n, ch, S, S)) by its row of `offsets` (B * n, 2),
    edges replicated. Replicate-padding then cropping equals reading clamped indices, which this does,
    so a motion image given the same offsets as its camera image stays aligned with it."""
    b, n = images.shape[:2]
    s = images.shape[2] if channels_last else images.shape[3]
    flat = images.reshape(b * n, *images.shape[2:])
    grid = torch.arange(s, device=images.device)
    rows = (grid[None] + offsets[:, :1]).clamp(0, s - 1)  # (B n, S)
    cols = (grid[None] + offsets[:, 1:]).clamp(0, s - 1)
    which = torch.arange(b * n, device=images.device)[:, None, None]
    if channels_last:
        return flat[which, rows[:, :, None], cols[:, None, :]].reshape(images.shape)
    # Advanced indices around a slice put the indexed dims first: (B n, S, S, ch).
    return flat[which, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2).reshape(images.shape)
