"""The flow-matching core every planner shares (openpi's conventions): x_t = t * noise + (1 - t) *
actions, the network predicts the velocity noise - actions, t ~ Beta(1.5, 1) * 0.999 + 0.001, and
sampling integrates from t = 1 to t = 0 with Euler steps, in normalised units (see `Normalizer`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from dsdyn.models.planner.config import PlannerConfig

if TYPE_CHECKING:
    from dsdyn.models.rtc import Guidance


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of flow time t in [0, 1]: (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device, dtype=t.dtype) / half)
    angles = t[:, None] * 1000.0 * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def sample_time(n: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """Flow times t ~ Beta(1.5, 1) * 0.999 + 0.001, drawn by inverse CDF (F(x) = x^1.5) from `generator`."""
    u = torch.rand(n, generator=generator, device=device)
    return u ** (1.0 / 1.5) * 0.999 + 0.001


class FlowMatching(nn.Module):
    """Conditional flow matching over action chunks, whatever conditions it: subclasses encode their
    inputs into a prefix (B, P, d) with a padding mask and predict the velocity of a noisy chunk."""

    cfg: PlannerConfig

    def velocity(
        self, x_t: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor:
        raise NotImplementedError

    def loss(
        self,
        prefix: torch.Tensor,
        pad: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Conditional flow-matching loss for normalised target chunks (B, H, A)."""
        b = actions.shape[0]
        noise = torch.randn(actions.shape, generator=generator, device=actions.device, dtype=actions.dtype)
        t = sample_time(b, generator, actions.device)
        x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * actions
        return F.mse_loss(self.velocity(x_t, t, prefix, pad), noise - actions)

    def sample(
        self,
        prefix: torch.Tensor,
        pad: torch.Tensor,
        noise: torch.Tensor,
        steps: int | None = None,
        step_hook=None,
        guide: Guidance | None = None,
    ) -> torch.Tensor:
        """Integrate from noise (t = 1) to a chunk (t = 0) with Euler steps; returns (B, H, A).

        With `guide`, each step is pulled toward a previous chunk (Real-Time Chunking inpainting).
        """
        steps = steps or self.cfg.flow_steps
        x, dt = noise, -1.0 / steps
        for i in range(steps):
            t = torch.full((x.shape[0],), 1.0 + i * dt, device=x.device, dtype=x.dtype)
            if guide is None:
                with torch.no_grad():
                    v = self.velocity(x, t, prefix, pad)
            else:
                v = guide.velocity(self, x, t, prefix, pad)
            x = (x + dt * v).detach()
            if step_hook is not None:
                step_hook(i)
        return x


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of the given sizes, LayerNorm and GELU between (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers += [nn.LayerNorm(b), nn.GELU()]
    return nn.Sequential(*layers)
