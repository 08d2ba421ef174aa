"""The planner on state (`--inputs state`, the paper's Kinetix MLP)."""

from __future__ import annotations

import torch
from torch import nn

from dsdyn.models.planner.config import PROPRIO_DIM, PlannerConfig
from dsdyn.models.planner.flow import FlowMatching, mlp, time_embedding


class StatePlanner(FlowMatching):
    """The planner on state (the paper's Kinetix MLP): an MLP encodes the robot state, the object
    features and the instruction (mean of its word embeddings) into one conditioning vector; the
    velocity MLP reads it with the flattened noisy chunk and the flow time. Same flow matching,
    sampling, normalisation and RTC guidance as the Flow-Planner.

    The velocity MLP's first layer is split by input (chunk, time, condition: the sum is one linear
    layer of their concatenation), so the condition's share is computed once per chunk, in
    `encode_prefix`, not at every Euler step: at batch 1 on a CPU the steps are what inference costs.
    """

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        if cfg.object_dim < 1:
            raise ValueError("a planner on state needs object_dim > 0")
        self.cfg = cfg
        d, h, chunk = cfg.dim, cfg.hidden, cfg.horizon * cfg.action_dim
        self.text_embed = nn.Embedding(cfg.vocab_size, d)
        self.encoder = mlp([cfg.state_dim + cfg.object_dim + d + int(cfg.shift_input), h, h])
        self.condition_in = nn.Linear(h, h)
        self.chunk_in = nn.Linear(chunk, h, bias=False)
        self.time_in = nn.Linear(d, h, bias=False)
        self.net = nn.Sequential(nn.LayerNorm(h), nn.GELU(), mlp([h] * cfg.mlp_layers + [chunk]))
        # 1 where the planner reads an object feature, 0 on every body's velocity when it is blind to them.
        seen = torch.ones(cfg.object_dim)
        if not cfg.object_velocities:
            bodies = (cfg.object_dim - PROPRIO_DIM) // 10
            for j in range(bodies):
                seen[PROPRIO_DIM + 10 * j + 7 : PROPRIO_DIM + 10 * j + 10] = 0.0
        self.register_buffer("seen", seen, persistent=False)

    def encode_prefix(
        self,
        objects: torch.Tensor,
        state: torch.Tensor,
        text: torch.Tensor,
        text_mask: torch.Tensor,
        shift: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The conditioning vector's share of the velocity MLP's first layer as a one-token prefix
        (B, 1, hidden), and its (empty) padding mask. `shift` (B,): the steps the state was rolled
        forward through, read with `shift_input` (None: 0)."""
        mask = text_mask.to(state.dtype)[..., None]
        words = (self.text_embed(text) * mask).sum(1) / mask.sum(1).clamp_min(1.0)
        inputs = [state, objects * self.seen, words]
        if self.cfg.shift_input:
            shift = state.new_zeros(len(state)) if shift is None else shift.to(state)
            inputs.append(shift[:, None] / max(1, self.cfg.max_shift))
        cond = self.condition_in(self.encoder(torch.cat(inputs, dim=-1)))
        return cond[:, None], torch.zeros(state.shape[0], 1, dtype=torch.bool, device=state.device)

    def condition(self, b) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoded prefix of a batch with objects, state, shift, text and text_mask."""
        return self.encode_prefix(b.objects, b.state, b.text, b.text_mask, b.shift)

    def velocity(
        self, x_t: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor:
        b, h, a = x_t.shape
        first = self.chunk_in(x_t.flatten(1)) + self.time_in(time_embedding(t, self.cfg.dim)) + prefix[:, 0]
        return self.net(first).view(b, h, a)
