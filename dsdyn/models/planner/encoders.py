"""Image tokenisers of the Flow-Planner: keypoint tokens (spatial softmax over a small conv net),
the pooled-grid tokens of the first design, and the estimate head's per-camera `SpatialSoftmax`."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dsdyn.models.planner.config import ENCODERS, PlannerConfig


class KeypointTokens(nn.Module):
    """Image -> keypoint tokens: a 4x4 patchifying conv and a 3x3 conv at quarter resolution (with
    coordinate channels, so filters can tell where they are), then *spatial softmax*: each of K
    attention maps becomes the expected (x, y) of its activation, how peaked it is, and the features
    it averages there; one token each (an MLP of those, plus a learned embedding of the keypoint).

    Average pooling a map to a coarse grid loses where a 2-5 px target is; a keypoint keeps its
    position to a fraction of a pixel (Diffusion Policy and robomimic pool this way for that reason).
    """

    def __init__(self, in_channels: int, width: int, dim: int, keypoints: int, stride: int = 4):
        super().__init__()
        w = width
        if stride not in (2, 4):
            raise ValueError(f"keypoint_stride must be 2 or 4, not {stride}")
        # A cheap branch over the image itself (receptive field 4 px) sharpens the maps to half
        # resolution: a 3 px target is then half a cell, not a quarter of one.
        self.fine = (
            nn.Sequential(
                nn.Conv2d(in_channels + 2, w // 2, 4, 2, 1),
                nn.GroupNorm(1, w // 2),
                nn.GELU(),
                nn.Conv2d(w // 2, keypoints, 1),
            )
            if stride == 2
            else None
        )
        self.trunk = nn.Sequential(
            nn.Conv2d(in_channels + 2, w, 4, 4),
            nn.GroupNorm(max(1, w // 8), w),
            nn.GELU(),
            nn.Conv2d(w, 2 * w, 3, 1, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            nn.GELU(),
        )
        self.attend = nn.Conv2d(2 * w, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        self.point = nn.Sequential(nn.Linear(3 + 2 * w, dim), nn.GELU(), nn.Linear(dim, dim))
        self.embed = nn.Parameter(torch.zeros(keypoints, dim))
        nn.init.normal_(self.embed, std=0.02)

    @staticmethod
    def grid(h: int, w: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pixel-centre coordinates in [-1, 1], (h, w) each."""
        ys = torch.linspace(-1 + 1 / h, 1 - 1 / h, h, device=like.device, dtype=like.dtype)
        xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w, device=like.device, dtype=like.dtype)
        return torch.meshgrid(ys, xs, indexing="ij")

    @classmethod
    def with_coords(cls, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C + 2, H, W): the image with its pixels' x and y in [-1, 1] appended."""
        b, _, h, w = x.shape
        gy, gx = cls.grid(h, w, x)
        return torch.cat([x, gx.expand(b, 1, h, w), gy.expand(b, 1, h, w)], dim=1)

    def points(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, K, 3 + F): expected x, y in [-1, 1], the peak's log-probability above
        uniform as a share of its maximum (0 for a flat map, 1 for one cell), and the F trunk
        features averaged under the map."""
        x = self.with_coords(x)
        feats = self.trunk(x)  # (B, F, h/4, w/4)
        logits = self.attend(feats)  # (B, K, h/4, w/4)
        if self.fine is not None:  # context from the trunk, position from the fine branch
            logits = self.fine(x) + F.interpolate(logits, scale_factor=2, mode="nearest")
        b, k, hh, ww = logits.shape
        prob = (logits.flatten(2) / self.log_temperature.exp()).softmax(-1)  # (B, K, hh ww)
        py, px = self.grid(hh, ww, x)
        ex = (prob * px.flatten()).sum(-1)
        ey = (prob * py.flatten()).sum(-1)
        n = math.log(hh * ww)
        peak = (prob.amax(-1).clamp_min(1e-8).log() + n) / n
        f = feats.shape[-2:]
        coarse = prob.view(b, k, f[0], hh // f[0], f[1], ww // f[1]).sum((3, 5)).flatten(2)
        pooled = torch.einsum("bkn,bfn->bkf", coarse, feats.flatten(2))
        return torch.cat([torch.stack([ex, ey, peak], dim=-1), pooled], dim=-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, H, W) -> (B, K, dim)
        return self.point(self.points(x)) + self.embed


NONLINEARITY = {"gelu": nn.GELU, "relu": lambda: nn.ReLU(inplace=True)}
"""The module of each of the estimate head's encoder nonlinearities (config.ACTIVATIONS)."""


class SpatialSoftmax(nn.Module):
    """Image -> features that keep where things are: three 3x3 convs (the second of stride 2, with
    coordinate channels in) give K attention maps at half resolution; each becomes the expected
    (x, y) of its activation and the trunk features averaged under it. Returns (B, K * (2 + 2 width)).

    Measured against the planner's keypoint tokens on the target-location probe
    (experiments/perception_encoders.py): half-resolution maps over 3x3 convs locate a 2-5 px target
    to 2.5 cm after 4000 steps where quarter-resolution ones stay at 5-6 cm.

    `activation` is the trunk's nonlinearity, one of config.ACTIVATIONS: "gelu" or "relu" (in place on the
    GroupNorm's output, which its backward does not read: no copy of the full-resolution maps kept).
    With `spread`, each keypoint's log attention spread (`attention_spread`, in pixels, from 0.5) is
    appended to the features, (B, K * (3 + 2 width)): how sure the keypoint is of what it found, which
    the estimator then reads beside where it found it (`PlannerConfig.keypoint_spread`).
    With `offsets`, a 1x1 conv also gives every cell an (x, y) offset per keypoint, zero at the start,
    and each keypoint's position is the attention's expectation of cell + offset: where the cells it
    attends to place what they see, not the cells themselves (`PlannerConfig.keypoint_offsets`). Its
    spread stays the attention's own.
    """

    def __init__(
        self,
        in_channels: int,
        width: int,
        keypoints: int,
        activation: str = "gelu",
        spread: bool = False,
        offsets: bool = False,
    ):
        super().__init__()
        self.spread = spread
        w = width
        act = NONLINEARITY[activation]
        self.trunk = nn.Sequential(
            nn.Conv2d(in_channels + 2, w, 3, 1, 1),
            nn.GroupNorm(max(1, w // 8), w),
            act(),
            nn.Conv2d(w, 2 * w, 3, 2, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            act(),
            nn.Conv2d(2 * w, 2 * w, 3, 1, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            act(),
        )
        self.attend = nn.Conv2d(2 * w, keypoints, 1)
        self.offset = nn.Conv2d(2 * w, 2 * keypoints, 1) if offsets else None
        if self.offset is not None:  # no offset to start with: the plain keypoints
            nn.init.zeros_(self.offset.weight)
            nn.init.zeros_(self.offset.bias)
        self.out_dim = keypoints * (2 + 2 * w + int(spread))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features_and_spread(x, spread=False)[0]

    def features_and_spread(
        self, x: torch.Tensor, spread: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`forward`'s features and, with `spread`, each keypoint's attention spread (B, K): the standard
        deviation of the softmax's position, in pixels of the input image. A keypoint drawn to something
        in view sits within a few pixels; one whose object is out of sight spreads over the image
        (experiments/hidden_target.py)."""
        size = x.shape[-1]
        x = KeypointTokens.with_coords(x)
        if self.trunk[0].weight.is_contiguous(memory_format=torch.channels_last):
            x = x.contiguous(memory_format=torch.channels_last)  # the layout of its weights (channels_last)
        feats = self.trunk(x)  # (B, 2w, H/2, W/2)
        logits = self.attend(feats)
        prob, ex, ey = soft_argmax(logits)  # (B, K, n), (B, K), (B, K)
        pooled = torch.einsum("bkn,bfn->bkf", prob, feats.flatten(2))
        var = _spread_squared(prob, ex, ey, logits, size) if spread or self.spread else None
        if self.offset is not None:  # (B, 2, K, n): each cell's x offsets for the K keypoints, then its y
            offset = self.offset(feats).flatten(2).unflatten(1, (2, prob.shape[1]))
            shift = torch.einsum("bkn,bckn->bck", prob, offset)
            ex, ey = ex + shift[:, 0], ey + shift[:, 1]
        parts = [ex, ey, pooled.flatten(1)]
        if self.spread:  # the log of the spread from 0.5 px, its gradient finite on a one-cell peak
            parts.append(0.5 * var.clamp(min=0.25).log())
        return torch.cat(parts, dim=1), var.clamp(min=0).sqrt() if spread else None


def channels_last(module: nn.Module) -> nn.Module:
    """`module` with every `SpatialSoftmax` in it keeping its weights, and so running its convolutions,
    in channels-last (NHWC) memory: the trainer's layout, where a perception step of the estimate head
    (cpu preset, 2 cores) measured 7-12% faster than in the default layout, in three paired runs of
    both orders (`benchmarks/planner_speed.py --memory-format contiguous,channels_last`). The values
    are the same to float rounding; a loaded checkpoint runs in the default layout."""
    for m in module.modules():
        if isinstance(m, SpatialSoftmax):
            m.to(memory_format=torch.channels_last)
    return module


def attention_spread(logits: torch.Tensor, size: int) -> torch.Tensor:
    """(B, K, h, w) attention logits over a size x size image -> (B, K): the standard deviation of the
    softmax's position, in the image's pixels (0 on one cell of the map; about 0.41 size if uniform)."""
    return _spread_squared(*soft_argmax(logits), logits, size).clamp(min=0).sqrt()


def _spread_squared(
    prob: torch.Tensor, ex: torch.Tensor, ey: torch.Tensor, logits: torch.Tensor, size: int
) -> torch.Tensor:
    """The square of `attention_spread` (B, K), in pixels squared (rounding may leave it just under 0),
    from the softmax `soft_argmax` already gave."""
    py, px = KeypointTokens.grid(*logits.shape[-2:], logits)
    var = prob @ (px.flatten() ** 2 + py.flatten() ** 2) - ex**2 - ey**2  # in [-1, 1] units, squared
    return var * (size / 2) ** 2


def soft_argmax(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, K, h, w) logits -> the spatial softmax (B, K, h w) and its expected x, y in [-1, 1] (B, K)."""
    prob = logits.flatten(2).softmax(-1)
    py, px = KeypointTokens.grid(*logits.shape[-2:], logits)
    return prob, (prob * px.flatten()).sum(-1), (prob * py.flatten()).sum(-1)


class ConvTokens(nn.Module):
    """Image -> tokens: a 4x4 patchifying conv, a stride-2 conv, a 1x1 projection to the model width
    (GroupNorm, GELU between), pooled to a side x side grid, plus learned positions. Patchifying
    first keeps a 64x64 image at about half a million multiply-adds."""

    def __init__(self, in_channels: int, width: int, dim: int, side: int):
        super().__init__()
        w = width
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, w, 4, 4),
            nn.GroupNorm(max(1, w // 8), w),
            nn.GELU(),
            nn.Conv2d(w, 2 * w, 3, 2, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            nn.GELU(),
            nn.Conv2d(2 * w, dim, 1),
        )
        self.pool = nn.AdaptiveAvgPool2d(side)
        self.pos = nn.Parameter(torch.zeros(side * side, dim))
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, H, W) -> (B, side*side, dim)
        return self.pool(self.net(x)).flatten(2).transpose(1, 2) + self.pos


def image_encoder(cfg: PlannerConfig, in_channels: int) -> nn.Module:
    """The image tokeniser the config names (E_rgb and E_motion share the architecture)."""
    if cfg.encoder == "keypoints":
        return KeypointTokens(in_channels, cfg.conv_width, cfg.dim, cfg.keypoints, cfg.keypoint_stride)
    if cfg.encoder == "pool":
        return ConvTokens(in_channels, cfg.conv_width, cfg.dim, cfg.tokens_side)
    raise ValueError(f"unknown planner encoder {cfg.encoder!r}; one of {', '.join(ENCODERS)}")
