"""The transformer head (`--head transformer`, the paper's end-to-end design).

Prefix tokens: E_rgb tokens of every camera (shared weights, plus a camera embedding), E_motion tokens
of every camera (same architecture over the polar flow image, the direct flow encoding or the frame
`stride` steps back, depending on the variant), instruction tokens and one robot-state token. The
prefix is encoded once per chunk by a transformer; the action expert then denoises a chunk of H
actions, its tokens attending to each other and to the encoded prefix (never the other way round).
"""

from __future__ import annotations

import torch
from torch import nn

from dsdyn.models.planner.config import PlannerConfig
from dsdyn.models.planner.encoders import image_encoder
from dsdyn.models.planner.flow import FlowMatching, time_embedding


class Block(nn.Module):
    """Pre-LayerNorm transformer block; queries attend to `context` (themselves when None)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int = 4, cross: bool = False):
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim) if cross else None
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim))

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, pad: torch.Tensor | None = None
    ) -> torch.Tensor:
        q = self.norm_q(x)
        kv = q if self.norm_kv is None else self.norm_kv(context)
        x = x + self.attn(q, kv, kv, key_padding_mask=pad, need_weights=False)[0]
        return x + self.mlp(self.norm_mlp(x))


class FlowPlanner(FlowMatching):
    """Flow-matching action-chunk policy (see the module docstring)."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        if cfg.shift_input:
            raise ValueError("shift_input is for the state and estimate heads, not the transformer")
        self.cfg = cfg
        d, n_cam = cfg.dim, len(cfg.cameras)
        self.rgb_encoder = image_encoder(cfg, 3)
        self.motion_encoder = image_encoder(cfg, cfg.motion_channels) if cfg.motion_channels else None
        self.camera_embed = nn.Parameter(torch.zeros(n_cam, d))
        self.stream_embed = nn.Parameter(torch.zeros(2, d))  # rgb, motion
        self.text_embed = nn.Embedding(cfg.vocab_size, d)
        self.text_pos = nn.Parameter(torch.zeros(cfg.max_text, d))
        self.state_proj = nn.Linear(cfg.state_dim, d)
        self.prefix_blocks = nn.ModuleList(
            Block(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.prefix_layers)
        )
        self.prefix_norm = nn.LayerNorm(d)
        if cfg.aux_dim:
            self.aux_token = nn.Parameter(torch.zeros(1, d))
            self.aux_head = nn.Linear(d, cfg.aux_dim)
            nn.init.normal_(self.aux_token, std=0.02)
        self.action_in = nn.Sequential(nn.Linear(cfg.action_dim + d, d), nn.GELU(), nn.Linear(d, d))
        self.action_pos = nn.Parameter(torch.zeros(cfg.horizon, d))
        self.expert_blocks = nn.ModuleList(
            Block(d, cfg.heads, cfg.mlp_ratio, cross=True) for _ in range(cfg.expert_layers)
        )
        self.action_out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, cfg.action_dim))
        for p in (self.camera_embed, self.stream_embed, self.text_pos, self.action_pos):
            nn.init.normal_(p, std=0.02)

    # --- prefix ------------------------------------------------------------------------------
    def encode_rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        """rgb (B, C, 3, H, W) in [0, 1] -> RGB tokens (B, C * T, d)."""
        b, c = rgb.shape[:2]
        tokens = self.rgb_encoder(rgb.flatten(0, 1)).unflatten(0, (b, c))  # (B, C, T, d)
        return (tokens + self.camera_embed[:, None] + self.stream_embed[0]).flatten(1, 2)

    def encode_motion(self, motion: torch.Tensor | None) -> torch.Tensor | None:
        """motion (B, C, M, H, W) -> motion tokens (B, C * T, d); None for variants without one."""
        if self.motion_encoder is None:
            return None
        if motion is None:
            raise ValueError(f"the {self.cfg.variant} planner needs a motion input")
        b, c = motion.shape[:2]
        m = self.motion_encoder(motion.flatten(0, 1)).unflatten(0, (b, c))
        return (m + self.camera_embed[:, None] + self.stream_embed[1]).flatten(1, 2)

    def encode_images(self, rgb: torch.Tensor, motion: torch.Tensor | None) -> torch.Tensor:
        """rgb (B, C, 3, H, W) in [0, 1], motion (B, C, M, H, W) or None -> image tokens (B, N, d)."""
        return self.join_tokens(self.encode_rgb(rgb), self.encode_motion(motion))

    @staticmethod
    def join_tokens(rgb_tokens: torch.Tensor, motion_tokens: torch.Tensor | None) -> torch.Tensor:
        return rgb_tokens if motion_tokens is None else torch.cat([rgb_tokens, motion_tokens], dim=1)

    def encode_prefix(
        self, image_tokens: torch.Tensor, state: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Prefix tokens (B, P, d) and their padding mask (B, P), True where padded: image tokens,
        words, the state token and, with an auxiliary head, its token (last)."""
        b = state.shape[0]
        words = self.text_embed(text) + self.text_pos[: text.shape[1]]
        parts = [image_tokens, words, self.state_proj(state)[:, None]]
        if self.cfg.aux_dim:
            parts.append(self.aux_token.expand(b, 1, -1))
        prefix = torch.cat(parts, dim=1)
        pad = torch.cat(
            [
                torch.zeros(b, image_tokens.shape[1], dtype=torch.bool, device=state.device),
                ~text_mask,
                torch.zeros(b, len(parts) - 2, dtype=torch.bool, device=state.device),
            ],
            dim=1,
        )
        for block in self.prefix_blocks:
            prefix = block(prefix, pad=pad)
        return self.prefix_norm(prefix), pad

    def aux(self, prefix: torch.Tensor) -> torch.Tensor:
        """The auxiliary head's estimate (B, aux_dim) from an encoded prefix (normalised units)."""
        return self.aux_head(prefix[:, -1])

    # --- action expert -----------------------------------------------------------------------
    def velocity(
        self, x_t: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor:
        """Predicted velocity (B, H, A) of the noisy chunk x_t (B, H, A) at flow time t (B,)."""
        h = x_t.shape[1]
        temb = time_embedding(t, self.cfg.dim)[:, None].expand(-1, h, -1)
        x = self.action_in(torch.cat([x_t, temb], dim=-1)) + self.action_pos[:h]
        no_pad = torch.zeros(x.shape[0], h, dtype=torch.bool, device=x.device)
        key_pad = torch.cat([pad, no_pad], dim=1)
        for block in self.expert_blocks:
            x = block(x, context=torch.cat([prefix, x], dim=1), pad=key_pad)
        return self.action_out(x)

    def condition(self, b) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoded prefix of a batch with rgb, motion, state, text and text_mask."""
        tokens = self.encode_images(b.rgb, b.motion)
        return self.encode_prefix(tokens, b.state, b.text, b.text_mask)
