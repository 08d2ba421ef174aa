"""Real-Time Chunking's inference-time inpainting of a flow-matching chunk: the soft mask over the
chunk and the guidance that pulls sampling toward the previous chunk. It is an operation on the flow
model's sampling, so it lives beside the model; the `rtc` scheme (`dsdyn.runtime.executor`) decides
when a chunk is guided and hands the previous one to `PlannerPolicy.infer`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch


class Denoiser(Protocol):
    """What guidance needs of a planner: its flow-matching velocity (`FlowMatching.velocity`)."""

    def velocity(
        self, x: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor: ...


def rtc_weights(horizon: int, delay: int, execute: int) -> torch.Tensor:
    """Real-Time Chunking's soft mask over a chunk: 1 on the `delay` actions frozen to the previous
    chunk, then an exponential fall to 0 at horizon - execute (beyond it the old chunk has no say).

    W_i = 1 for i < d;  c (e^c - 1) / (e - 1) with c = (H - s - i) / (H - s - d + 1) for d <= i < H - s;
    0 for i >= H - s, where s is the execution horizon.
    """
    i = torch.arange(horizon, dtype=torch.float64)
    c = (horizon - execute - i) / (horizon - execute - delay + 1)
    w = c * (torch.exp(c) - 1) / (math.e - 1)
    w = torch.where(i < delay, torch.ones_like(w), w)
    return torch.where(i >= horizon - execute, torch.zeros_like(w), w).float()


@dataclass
class Guidance:
    """Pulls sampling toward `previous` (B, H, A), normalised and aligned to the new chunk's steps,
    weighted by `weights` (H,); guidance weight clipped at `beta` (RTC, after Pokle et al.'s PiGDM)."""

    previous: torch.Tensor
    weights: torch.Tensor
    beta: float = 5.0

    def velocity(
        self, model: Denoiser, x: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor:
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            v = model.velocity(x, t, prefix, pad)
            clean = x - t[:, None, None] * v  # one-step estimate of the chunk (t = 0)
            error = (self.previous - clean) * self.weights.to(x)[None, :, None]
            (pull,) = torch.autograd.grad(clean, x, grad_outputs=error)
        tau = 1.0 - float(t[0])  # RTC's time runs the other way: 0 noise, 1 data
        r2 = (1 - tau) ** 2 / (tau**2 + (1 - tau) ** 2)
        weight = self.beta if tau <= 0 else min(self.beta, (1 - tau) / (tau * r2))
        # x moves along -v as t falls, so subtracting the pull moves the estimate toward `previous`.
        return (v - weight * pull).detach()
