"""The Res-Refiner: a small pixel-based actor-critic that adds a bounded residual to each planned action.

Encoder (SERL's, per camera): ResNet-10 with GroupNorm (one basic block per stage), then a learned
spatial embedding: a kernel of shape (H', W', C, N) multiplied with the feature map and summed over
space gives C * N features, then Dense, LayerNorm, tanh. Proprioception: Dense, LayerNorm, tanh.

Actor: MLP over [image features, proprio, planner action] -> tanh-squashed Gaussian u in (-1, 1)^A.
The executed action is `offset + scale * u` added to the planner's action: in residual mode the
offset is 0 and the scale a fraction (10% by default) of each action dimension's range; in scratch
mode (no planner) offset and scale cover the whole range. The last layer starts near zero, so a new
refiner leaves the planner's behaviour unchanged.

Critics: an ensemble of MLPs with LayerNorm over [features, proprio, planner action, u], evaluated in
one batched pass (weights stacked along a leading ensemble axis).

On state (`inputs="state"`, the latency study's refiner) there are no cameras: the encoder is an MLP
over proprioception and the object features (`dsdyn.models.inputs.object_features`); actor, critics,
bound and modes are the same. On estimates (`inputs="estimate"`) the same MLP reads the frozen image
planner's estimate of those object features (its perception, run at every decision) in their place:
the state refiner's network on what the cameras show.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dsdyn.models.refiner_config import MODES, REFINER_INPUTS, RefinerConfig

LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


class BasicBlock(nn.Module):
    """ResNet basic block, run for `cams` cameras at once as grouped convolutions (separate weights)."""

    def __init__(self, cin: int, cout: int, stride: int, groups: int, cams: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cams * cin, cams * cout, 3, stride, 1, bias=False, groups=cams)
        self.norm1 = _group_norm(cout, groups, cams)
        self.conv2 = nn.Conv2d(cams * cout, cams * cout, 3, 1, 1, bias=False, groups=cams)
        self.norm2 = _group_norm(cout, groups, cams)
        self.skip = (
            nn.Sequential(
                nn.Conv2d(cams * cin, cams * cout, 1, stride, bias=False, groups=cams),
                _group_norm(cout, groups, cams),
            )
            if stride != 1 or cin != cout
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(y)) + self.skip(x))


def _group_norm(channels: int, groups: int, cams: int) -> nn.GroupNorm:
    """GroupNorm with `groups` groups per camera (groups never straddle cameras: channels are
    camera-major)."""
    return nn.GroupNorm(cams * min(groups, channels), cams * channels)


class SpatialEmbedding(nn.Module):
    """Learned spatial embedding, per camera n: out[b, n, c, k] = sum_{h, w} x[b, n, c, h, w] *
    kernel[n, h, w, c, k], flattened to (B, n, C * K)."""

    def __init__(self, cams: int, height: int, width: int, channels: int, blocks: int):
        super().__init__()
        self.kernel = nn.Parameter(torch.empty(cams, height, width, channels, blocks))
        nn.init.normal_(self.kernel, std=1.0 / math.sqrt(height * width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, n, C, H, W) -> (B, n, C * K)
        return torch.einsum("bnchw,nhwck->bnck", x, self.kernel).flatten(2)


class EnsembleLinear(nn.Module):
    """`num` independent linear layers applied to a (num, B, in) batch in one bmm."""

    def __init__(self, num: int, cin: int, cout: int):
        super().__init__()
        bound = 1.0 / math.sqrt(cin)
        self.weight = nn.Parameter(torch.empty(num, cin, cout).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num, 1, cout).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class Encoder(nn.Module):
    """Per camera: ResNet-10 (GroupNorm), spatial embedding, Dense + LayerNorm + tanh; plus the
    proprioception layer; features concatenated. The cameras' encoders have separate weights but run
    as one grouped network (half the operations of two, which is what batch-1 latency is made of)."""

    def __init__(self, cfg: RefinerConfig):
        super().__init__()
        w, g, n = cfg.widths, cfg.norm_groups, len(cfg.cameras)
        self.cams = n
        self.stem = nn.Sequential(
            nn.Conv2d(3 * n, n * w[0], 7, 2, 3, bias=False, groups=n), _group_norm(w[0], g, n), nn.ReLU()
        )
        self.pool = nn.MaxPool2d(3, 2, 1)
        stages, cin = [], w[0]
        for i, cout in enumerate(w):
            stages.append(BasicBlock(cin, cout, 1 if i == 0 else 2, g, n))
            cin = cout
        self.stages = nn.Sequential(*stages)
        side = cfg.image_size // 4 // 2 ** (len(w) - 1)  # stem and pool halve it, each later stage too
        if side < 1:
            raise ValueError(f"image_size {cfg.image_size} is too small for {len(w)} stages")
        self.channels = cin
        self.spatial = SpatialEmbedding(n, side, side, cin, cfg.spatial_blocks)
        self.head = EnsembleLinear(n, cin * cfg.spatial_blocks, cfg.feature_dim)
        self.head_norm = nn.LayerNorm(cfg.feature_dim, elementwise_affine=False)
        self.head_gain = nn.Parameter(torch.ones(n, 1, cfg.feature_dim))
        self.head_bias = nn.Parameter(torch.zeros(n, 1, cfg.feature_dim))
        self.proprio = nn.Sequential(nn.Linear(cfg.state_dim, cfg.proprio_dim), nn.LayerNorm(cfg.proprio_dim))
        self.out_dim = n * cfg.feature_dim + cfg.proprio_dim

    def forward(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """images (B, n, S, S, 3) uint8 with S = image_size, state (B, state_dim) -> (B, out_dim)."""
        b, n, s = images.shape[0], self.cams, images.shape[2]
        x = images.permute(0, 1, 4, 2, 3).reshape(b, n * 3, s, s).float() * (1.0 / 255.0)
        x = self.stages(self.pool(self.stem(x)))  # (B, n * C, h, w), camera-major channels
        x = self.spatial(x.view(b, n, self.channels, *x.shape[-2:]))  # (B, n, C * K)
        x = self.head(x.transpose(0, 1))  # (n, B, F)
        x = torch.tanh(self.head_norm(x) * self.head_gain + self.head_bias)
        return torch.cat([*x, torch.tanh(self.proprio(state))], dim=-1)


class StateEncoder(nn.Module):
    """The refiner's encoder on state: two Dense + LayerNorm + tanh layers over [proprio, objects]."""

    def __init__(self, cfg: RefinerConfig):
        super().__init__()
        w = cfg.proprio_dim
        self.net = nn.Sequential(
            nn.Linear(cfg.state_dim, w),
            nn.LayerNorm(w),
            nn.Tanh(),
            nn.Linear(w, w),
            nn.LayerNorm(w),
            nn.Tanh(),
        )
        self.out_dim = w

    def forward(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """images (B, 0, ...) are ignored (there are no cameras); state (B, state_dim) -> (B, out_dim)."""
        return self.net(state)


class Actor(nn.Module):
    """Tanh-squashed Gaussian over u given [features, planner action]."""

    def __init__(self, cfg: RefinerConfig, in_dim: int):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Linear(in_dim + cfg.action_dim, cfg.hidden),
            nn.LayerNorm(cfg.hidden),
            nn.ReLU(),
            nn.Linear(cfg.hidden, cfg.hidden),
            nn.ReLU(),
        )
        self.mean = nn.Linear(cfg.hidden, cfg.action_dim)
        self.log_std = nn.Linear(cfg.hidden, cfg.action_dim)
        # Start near a zero residual: ResiP's std 0.01 still left |u| up to 0.1 behind 256 hidden units.
        nn.init.normal_(self.mean.weight, std=1e-3)
        nn.init.normal_(self.log_std.weight, std=0.01)
        for layer in (self.mean, self.log_std):
            nn.init.zeros_(layer.bias)
        nn.init.constant_(self.log_std.bias, -1.0)

    def forward(self, features: torch.Tensor, planned: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(torch.cat([features, planned], -1))
        log_std = self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean(h), log_std

    def sample(
        self, features: torch.Tensor, planned: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample u (B, A) in (-1, 1) and its log-probability (B,)."""
        mean, log_std = self(features, planned)
        std = log_std.exp()
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        pre = mean + std * noise
        u = torch.tanh(pre)
        log_prob = (-0.5 * noise**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1)  # tanh Jacobian
        return u, log_prob

    def mode(self, features: torch.Tensor, planned: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mean) (B, A), used for evaluation and SFT."""
        return torch.tanh(self(features, planned)[0])


class CriticEnsemble(nn.Module):
    """num_qs Q-functions with LayerNorm over [features, planner action, u]; returns (num_qs, B)."""

    def __init__(self, cfg: RefinerConfig, in_dim: int):
        super().__init__()
        n, h = cfg.num_qs, cfg.hidden
        self.l1 = EnsembleLinear(n, in_dim + 2 * cfg.action_dim, h)
        self.n1 = nn.LayerNorm(h)
        self.l2 = EnsembleLinear(n, h, h)
        self.n2 = nn.LayerNorm(h)
        self.out = EnsembleLinear(n, h, 1)
        self.num = n

    def forward(self, features: torch.Tensor, planned: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        x = torch.cat([features, planned, u], -1).expand(self.num, -1, -1)  # (Q, B, in)
        x = F.relu(self.n1(self.l1(x)))
        x = F.relu(self.n2(self.l2(x)))
        return self.out(x).squeeze(-1)


class Refiner(nn.Module):
    """Encoder, actor and critics of the Res-Refiner. The actor reads the encoder's features detached
    (DrQ / SERL practice): only the critic loss shapes the encoder."""

    def __init__(self, cfg: RefinerConfig):
        super().__init__()
        if cfg.mode not in MODES:
            raise ValueError(f"unknown refiner mode {cfg.mode!r}; valid: {', '.join(MODES)}")
        if cfg.inputs not in REFINER_INPUTS or (cfg.inputs != "images") != (not cfg.cameras):
            raise ValueError(
                f"refiner inputs {cfg.inputs!r} with cameras {cfg.cameras}: images has some, the others none"
            )
        self.cfg = cfg
        self.encoder = Encoder(cfg) if cfg.inputs == "images" else StateEncoder(cfg)
        self.actor = Actor(cfg, self.encoder.out_dim)
        self.critic = CriticEnsemble(cfg, self.encoder.out_dim)
        scale, offset = cfg.scale_offset
        self.register_buffer("scale", scale, persistent=False)
        self.register_buffer("offset", offset, persistent=False)

    def to_action(self, u: torch.Tensor) -> torch.Tensor:
        """u in (-1, 1) -> residual (or, in scratch mode, full action) in env units."""
        return self.offset + self.scale * u

    def from_action(self, residual: torch.Tensor, margin: float = 1e-3) -> torch.Tensor:
        """The inverse of `to_action`, clipped inside (-1, 1) (labels may exceed the bound)."""
        return ((residual - self.offset) / self.scale).clamp(-1 + margin, 1 - margin)

    @torch.no_grad()
    def act(
        self,
        images: torch.Tensor,
        state: torch.Tensor,
        planned: torch.Tensor,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Residual (B, A) in env units and its u in (-1, 1): the policy's mode; with a generator
        (acting while training) a sample of the Gaussian; with `noise` (B, A) the mode plus that noise,
        clipped to [-1, 1] (a deterministic actor's exploration)."""
        feats = self.encoder(images, state)
        if noise is not None:
            u = (self.actor.mode(feats, planned) + noise).clamp(-1.0, 1.0)
        elif generator is not None:
            u = self.actor.sample(feats, planned, generator)[0]
        else:
            u = self.actor.mode(feats, planned)
        return self.to_action(u), u
