"""The Flow-Planner: a flow-matching policy over action chunks, conditioned on RGB, motion, text and state.

Prefix tokens: E_rgb tokens of every camera (shared weights, plus a camera embedding), E_motion tokens
of every camera (same architecture over the polar flow image, the direct flow encoding or the frame
`stride` steps back, depending on the variant), instruction tokens and one robot-state token. The
prefix is encoded once per chunk by a transformer; the action expert then denoises a chunk of H
actions, its tokens attending to each other and to the encoded prefix (never the other way round).

Flow matching follows openpi: x_t = t * noise + (1 - t) * actions, the network predicts the velocity
noise - actions, t ~ Beta(1.5, 1) * 0.999 + 0.001, and sampling integrates from t = 1 to t = 0 with
Euler steps. Everything is in normalised units (see `Normalizer`).

Robot state, as the planner sees it: the 7 commanded joint targets and the last gripper command
(`qtarget` and `gripper_cmd`), the state a latency-aware runtime rolls forward by adding the deltas of
the actions still buffered.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class Variant:
    """One planner variant: its motion stream and whether it trains with the time shift."""

    description: str
    motion: Literal["none", "polar", "direct", "past"]
    """The motion stream E_motion reads: none, the polar flow image (3 channels), the direct 2-channel
    flow encoding, or the frame `flow_stride` steps back (3 channels)."""
    time_shift: bool
    """Trained with the future-state (time-shift) augmentation."""

    @property
    def motion_channels(self) -> int:
        return {"none": 0, "polar": 3, "direct": 2, "past": 3}[self.motion]

    @property
    def uses_flow(self) -> bool:
        return self.motion in ("polar", "direct")


VARIANTS: dict[str, Variant] = {
    "full": Variant("RGB + polar flow + time shift (DSDyn)", "polar", True),
    "no-flow": Variant("RGB + time shift (VLASH)", "none", True),
    "no-future": Variant("RGB + polar flow, no time shift", "polar", False),
    "direct-flow": Variant("the 2-channel flow instead of the polar image", "direct", True),
    "frame-stack": Variant("the past frame instead of flow", "past", True),
    "base": Variant(
        "RGB only, no time shift (the plain VLA the execution-scheme baselines run)", "none", False
    ),
}
NO_TIME_SHIFT = tuple(name for name, v in VARIANTS.items() if not v.time_shift)
INPUTS = ("images", "state")
HEADS = ("transformer", "estimate")
PROPRIO_DIM = 11
"""The measured robot part at the front of the object features (joints 7, gripper 1, TCP 3): what an
image planner reads as it is; the rest (the objects) it has to estimate from its images."""
STATE_VARIANTS = ("full", "base")
"""On state there is no motion stream: a planner is trained with time shift (full) or without (base)."""
OUTLIER_STD = 10.0
"""Perception targets are clipped to this many standard deviations of the demonstrations: an object
knocked or flung by a policy (DAgger data) otherwise rules the loss (the recipe's DAgger set reaches
525 std, mean square 17 against 0.84 on demonstrations, whose largest is 28)."""


@dataclass(frozen=True)
class PlannerConfig:
    """Everything needed to rebuild a Flow-Planner (saved as the checkpoint's config.json)."""

    variant: str = "full"
    """One of VARIANTS (on state: full or base, with or without time shift)."""
    inputs: str = "images"
    """One of INPUTS: "images" (RGB, motion, text, state: the Flow-Planner) or "state" (the robot
    state, the objects' state and the instruction: the paper's MLP planner of its Kinetix study)."""
    cameras: tuple[str, ...] = ("front", "wrist")
    image_size: int = 64
    """Camera resolution the planner was trained on (set from the data)."""
    conv_width: int = 16
    """Channels of the first conv stage of each image encoder (doubling in the second)."""
    dim: int = 64
    head: str = "transformer"
    """images: how the planner reads its image features, one of HEADS. "transformer": image tokens,
    words and state form a prefix that a transformer action expert attends to (the first design).
    "estimate": perception, then planning: the image features are read into an estimate of the
    objects' state (the state track's object features, learned first from the demonstrations'
    privileged state) and the state track's MLP plans from that estimate (see `EstimatingPlanner`)."""
    encoder: str = "keypoints"
    """transformer head: image tokeniser, one of ENCODERS: "keypoints" (spatial-softmax keypoints, one
    token each) or "pool" (the first design: a feature map average-pooled to a grid; old checkpoints)."""
    tokens_side: int = 3
    """pool: each image becomes tokens_side x tokens_side tokens."""
    keypoints: int = 16
    """keypoints: tokens per image, each the expected image position of one learned feature map."""
    keypoint_stride: int = 4
    """keypoints: pixels per attention-map cell (4: the trunk's quarter-resolution maps; 2: half
    resolution, a fine branch over the image added to the trunk's logits, which measured 1.9x slower
    per training step with no better target error after 500 steps)."""
    prefix_layers: int = 1
    expert_layers: int = 2
    heads: int = 4
    mlp_ratio: int = 2
    horizon: int = 10
    """Actions per chunk (H)."""
    action_dim: int = 8
    state_dim: int = 8
    vocab_size: int = 512
    max_text: int = 12
    flow_steps: int = 10
    """Euler steps from noise to actions at inference."""
    max_shift: int = 4
    """Largest time shift D of the future-state augmentation (0: none)."""
    shift_input: bool = False
    """state, estimate head, trained with time shift: the planner is also told the shift d, the
    actions its state was rolled forward through (training: the sample's shift; at run time: the
    pending actions the scheme rolled through, 0 without roll-forward). Without it a robot at rest
    looks the same at every d while the objects have moved on, so the planner averages over d."""
    aux_dim: int = 6
    """Outputs of the auxiliary head (0: none). While training, a learned prefix token is regressed
    onto the moving target's position relative to the TCP and its velocity (privileged state, known
    in demonstrations), so the image encoders learn where the target is; nothing acts on it."""
    object_dim: int = 0
    """state, estimate head: length of the object features (see `dsdyn.models.inputs.object_features`)."""
    geometric_slots: int = 0
    """estimate head: the first this many front keypoints (trained onto bodies, see
    `dsdyn.models.locate`) are also read through the fixed front camera: each one's ray cut with the
    horizontal plane at its body's typical height gives a world point that the estimator reads beside
    the image features (0: none). Measured (experiments/keypoint_geometry.py): a supervised keypoint
    with the true height locates the target to 0.3-0.6 cm where the estimator's MLP is 2.4-4 cm off."""
    geometric_prior: int = 0
    """estimate head with `geometric_slots`: the first this many tracked bodies' positions are built
    from the plane points instead of being read off them by the MLP: a learned choice of slot (which
    keypoint is body j in this scene, trained onto the task's slot), that point minus the TCP, plus the
    estimator's output as a correction (height off the plane, a body held in the hand). 0: the MLP
    estimates every position (the plane points only as inputs)."""
    geometric_correction: bool = True
    """estimate head with `geometric_prior`: the estimator's output is added to the prior's positions
    (False: the chosen plane points alone, e.g. to measure what the correction adds)."""
    geometric_wrist: bool = False
    """estimate head with `geometric_slots`: the wrist camera's keypoints give plane points too, through
    the camera where forward kinematics of the measured joints puts it (it sees the target near the
    grasp, where the arm hides it from the front camera); the prior chooses among both cameras' points."""
    motion_velocity: bool = False
    """estimate head with a motion stream: E_motion's features feed only the bodies' velocities, through
    their own MLP (beside E_rgb's features, not trained through them); positions, orientations, the
    slot choice and the context come from E_rgb alone. Measured with one estimator reading both
    streams: the front keypoints 1.35 px off on held-out episodes against 1.14 without a motion
    stream, the target 3.6 cm off against 2.6."""
    hidden: int = 256
    """state, estimate head: width of the MLPs."""
    mlp_layers: int = 3
    """state, estimate head: hidden layers of the velocity MLP."""
    flow_method: str = "dis"
    flow_quality: str = "ultrafast"
    flow_stride: int = 4
    flow_max_speed: float = 4.0

    @property
    def motion_channels(self) -> int:
        return 0 if self.inputs == "state" else VARIANTS[self.variant].motion_channels

    def serves(self, variant: str) -> bool:
        """Whether this planner is what a method needing `variant` runs: that variant itself or, on
        state (no motion stream), any variant trained the same way (with or without time shift)."""
        if self.inputs == "state":
            return VARIANTS[variant].time_shift == VARIANTS[self.variant].time_shift
        return variant == self.variant

    @property
    def uses_flow(self) -> bool:
        """Whether the motion stream is optical flow (so the runtime must compute it)."""
        return self.inputs == "images" and VARIANTS[self.variant].uses_flow

    @property
    def estimates_objects(self) -> bool:
        """Whether the planner reads its images into an estimate of the object state (the estimate
        head), so it also takes the measured robot state (qpos, gripper, ee_pos)."""
        return self.inputs == "images" and self.head == "estimate"

    @property
    def uses_past_frame(self) -> bool:
        """Whether the motion stream is the frame `flow_stride` steps back."""
        return self.inputs == "images" and VARIANTS[self.variant].motion == "past"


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


class SpatialSoftmax(nn.Module):
    """Image -> features that keep where things are: three 3x3 convs (the second of stride 2, with
    coordinate channels in) give K attention maps at half resolution; each becomes the expected
    (x, y) of its activation and the trunk features averaged under it. Returns (B, K * (2 + 2 width)).

    Measured against the planner's keypoint tokens on the target-location probe
    (experiments/perception_encoders.py): half-resolution maps over 3x3 convs locate a 2-5 px target
    to 2.5 cm after 4000 steps where quarter-resolution ones stay at 5-6 cm.
    """

    def __init__(self, in_channels: int, width: int, keypoints: int):
        super().__init__()
        w = width
        self.trunk = nn.Sequential(
            nn.Conv2d(in_channels + 2, w, 3, 1, 1),
            nn.GroupNorm(max(1, w // 8), w),
            nn.GELU(),
            nn.Conv2d(w, 2 * w, 3, 2, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            nn.GELU(),
            nn.Conv2d(2 * w, 2 * w, 3, 1, 1),
            nn.GroupNorm(max(1, w // 4), 2 * w),
            nn.GELU(),
        )
        self.attend = nn.Conv2d(2 * w, keypoints, 1)
        self.out_dim = keypoints * (2 + 2 * w)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.trunk(KeypointTokens.with_coords(x))  # (B, 2w, H/2, W/2)
        prob, ex, ey = soft_argmax(self.attend(feats))  # (B, K, n), (B, K), (B, K)
        pooled = torch.einsum("bkn,bfn->bkf", prob, feats.flatten(2))
        return torch.cat([ex, ey, pooled.flatten(1)], dim=1)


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


ENCODERS = ("keypoints", "pool")


def image_encoder(cfg: PlannerConfig, in_channels: int) -> nn.Module:
    """The image tokeniser the config names (E_rgb and E_motion share the architecture)."""
    if cfg.encoder == "keypoints":
        return KeypointTokens(in_channels, cfg.conv_width, cfg.dim, cfg.keypoints, cfg.keypoint_stride)
    if cfg.encoder == "pool":
        return ConvTokens(in_channels, cfg.conv_width, cfg.dim, cfg.tokens_side)
    raise ValueError(f"unknown planner encoder {cfg.encoder!r}; one of {', '.join(ENCODERS)}")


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


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of the given sizes, LayerNorm and GELU between (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers += [nn.LayerNorm(b), nn.GELU()]
    return nn.Sequential(*layers)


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
        inputs = [state, objects, words]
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


class EstimatingPlanner(FlowMatching):
    """The Flow-Planner as perception, then planning. E_rgb and E_motion (the same `SpatialSoftmax`
    architecture, one per camera) read the images and the motion stream into features; an MLP turns
    those and the measured robot state (joints, gripper, TCP; never rolled forward) into an estimate
    of everything else in the state track's object features (every tracked body's position relative
    to the TCP, orientation and velocity, the task's context); the state track's MLP planner
    (`StatePlanner`) then plans from the estimate, the commanded state and the instruction.

    Trained in two phases (train-planner's `perception_steps`): the encoders and the estimator
    regress the demonstrations' privileged object state, then, frozen, they feed the planner's flow
    matching. Splitting the two is what makes it trainable on a CPU: the planner needs ~12000 steps
    of batch 256 (measured on state), which it takes on estimates computed once, while the encoders
    need ~3000 steps of batch 64 on images.
    """

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        if cfg.object_dim <= PROPRIO_DIM:
            raise ValueError("an estimating planner needs object_dim > PROPRIO_DIM")
        self.cfg = cfg
        n_cam = len(cfg.cameras)
        self.rgb_encoders = nn.ModuleList(
            SpatialSoftmax(3, cfg.conv_width, cfg.keypoints) for _ in range(n_cam)
        )
        self.motion_encoders = (
            nn.ModuleList(
                SpatialSoftmax(cfg.motion_channels, cfg.conv_width, cfg.keypoints) for _ in range(n_cam)
            )
            if cfg.motion_channels
            else None
        )
        self.rgb_dim = sum(e.out_dim for e in self.rgb_encoders)
        features = self.rgb_dim * (2 if self.motion_encoders is not None else 1)
        if cfg.motion_velocity and self.motion_encoders is None:
            raise ValueError("motion_velocity needs a variant with a motion stream")
        h = cfg.hidden
        bodies = (cfg.object_dim - PROPRIO_DIM) // 10
        # What reads the motion stream: the velocity MLP alone, or the estimator and the selector.
        self.velocity_estimator = (
            mlp([features + PROPRIO_DIM, h, h, 3 * bodies]) if cfg.motion_velocity else None
        )
        features = self.rgb_dim if cfg.motion_velocity else features
        g = cfg.geometric_slots
        if g > cfg.keypoints:
            raise ValueError(f"geometric_slots ({g}) cannot exceed the keypoints per image ({cfg.keypoints})")
        if cfg.geometric_wrist and (not g or "wrist" not in cfg.cameras):
            raise ValueError("geometric_wrist needs geometric_slots and a wrist camera")
        points = g * (2 if cfg.geometric_wrist else 1)  # plane points: the front camera's, then the wrist's
        self.estimator = mlp([features + PROPRIO_DIM + 3 * points, h, h, cfg.object_dim - PROPRIO_DIM])
        self.planner = StatePlanner(cfg)
        if g:  # the front camera and each slot's plane height: set by the trainer, saved with the weights
            self.register_buffer("camera_pos", torch.zeros(3))
            self.register_buffer("camera_mat", torch.eye(3))
            self.register_buffer("camera_focal", torch.ones(()))
            self.register_buffer("slot_height", torch.zeros(g))
        if cfg.geometric_wrist:  # the wrist camera in the TCP's frame (position, axes as columns)
            self.register_buffer("wrist_pos", torch.zeros(3))
            self.register_buffer("wrist_mat", torch.eye(3))
            self.register_buffer("wrist_focal", torch.ones(()))
        p = cfg.geometric_prior
        if p and not g:
            raise ValueError("geometric_prior builds on the plane points: it needs geometric_slots")
        if p > (cfg.object_dim - PROPRIO_DIM) // 10:
            raise ValueError(f"geometric_prior ({p}) cannot exceed the tracked bodies of the object features")
        self.selector = mlp([features + PROPRIO_DIM, h, p * points]) if p else None
        if p or cfg.geometric_wrist:  # the object features' statistics: world points <-> normalised
            self.register_buffer("objects_mean", torch.zeros(cfg.object_dim))
            self.register_buffer("objects_std", torch.ones(cfg.object_dim))

    def perception(self) -> list[nn.Module]:
        """The modules of the perception phase (the encoders and the estimator)."""
        modules = (
            self.rgb_encoders,
            self.motion_encoders,
            self.estimator,
            self.selector,
            self.velocity_estimator,
        )
        return [m for m in modules if m is not None]

    # --- perception ------------------------------------------------------------------------
    def encode_rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        """rgb (B, C, 3, H, W) in [0, 1] -> E_rgb features (B, F) of every camera."""
        return torch.cat([e(rgb[:, i]) for i, e in enumerate(self.rgb_encoders)], dim=1)

    def encode_motion(self, motion: torch.Tensor | None) -> torch.Tensor | None:
        """motion (B, C, M, H, W) -> E_motion features (B, F); None for variants without one."""
        if self.motion_encoders is None:
            return None
        if motion is None:
            raise ValueError(f"the {self.cfg.variant} planner needs a motion input")
        return torch.cat([e(motion[:, i]) for i, e in enumerate(self.motion_encoders)], dim=1)

    @staticmethod
    def join_tokens(rgb: torch.Tensor, motion: torch.Tensor | None) -> torch.Tensor:
        return rgb if motion is None else torch.cat([rgb, motion], dim=1)

    def encode_images(self, rgb: torch.Tensor, motion: torch.Tensor | None) -> torch.Tensor:
        """rgb (B, C, 3, H, W) in [0, 1], motion (B, C, M, H, W) or None -> image features (B, F)."""
        return self.join_tokens(self.encode_rgb(rgb), self.encode_motion(motion))

    def plane_points(self, features: torch.Tensor, proprio: torch.Tensor | None = None) -> torch.Tensor:
        """(B, F) image features -> (B, geometric_slots, 3): where each geometric slot's front keypoint
        ray meets the plane at the slot's height (world, metres); with `geometric_wrist` (and the
        normalised measured robot state `proprio`), then the wrist keypoints' (B, 2 * geometric_slots, 3)."""
        front = self._cut(
            self.keypoints(features, "front"), self.camera_pos, self.camera_mat, self.camera_focal
        )
        if not self.cfg.geometric_wrist:
            return front
        if proprio is None:
            raise ValueError("the wrist camera's plane points need the measured robot state")
        q = proprio[:, :7] * self.objects_std[:7] + self.objects_mean[:7]
        tcp, rot = _panda_kinematics(q.device).tcp(q)
        pos = tcp + rot @ self.wrist_pos
        mat = rot @ self.wrist_mat
        wrist = self._cut(self.keypoints(features, "wrist"), pos[:, None], mat[:, None], self.wrist_focal)
        return torch.cat([front, wrist], dim=1)

    def _cut(
        self, keypoints: torch.Tensor, pos: torch.Tensor, mat: torch.Tensor, focal: torch.Tensor
    ) -> torch.Tensor:
        """Keypoints (B, K, 2) of a camera at pos (3 or B, 1, 3), axes mat (3, 3 or B, 1, 3, 3) -> (B, g, 3)
        world points where the geometric slots' rays meet their planes."""
        points = keypoints[:, : self.cfg.geometric_slots]  # x, y in [-1, 1]
        half = self.cfg.image_size / 2
        local = torch.stack([points[..., 0] * half / focal, -points[..., 1] * half / focal], -1)
        local = torch.cat([local, -torch.ones_like(local[..., :1])], -1)
        direction = (mat @ local[..., None])[..., 0]  # camera axes -> world
        # Rays in view point down; clamp so a stray keypoint cannot send the point to infinity.
        t = (self.slot_height - pos[..., 2]) / direction[..., 2].clamp(max=-0.05)
        return pos + t.clamp(0.0, 5.0)[..., None] * direction

    def select(self, features: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """(B, geometric_prior, points) logits: which plane point is each body (with `geometric_wrist`
        the front camera's slots, then the wrist camera's)."""
        logits = self.selector(torch.cat([features, proprio], dim=1))
        return logits.view(len(features), self.cfg.geometric_prior, -1)

    def slot_logits(self, logits: torch.Tensor) -> torch.Tensor:
        """(B, geometric_prior, points) choice logits -> (B, geometric_prior, geometric_slots): which
        slot, whichever camera sees it (the camera is left to the position loss)."""
        return logits.unflatten(-1, (-1, self.cfg.geometric_slots)).logsumexp(-2)

    def prior_positions(
        self, points: torch.Tensor, logits: torch.Tensor, proprio: torch.Tensor
    ) -> torch.Tensor:
        """(B, geometric_prior * 3) normalised positions relative to the TCP of the first bodies: the
        chosen slots' plane points (B, g, 3 world) minus the measured TCP."""
        mean, std = self.objects_mean, self.objects_std
        robot = slice(PROPRIO_DIM - 3, PROPRIO_DIM)  # the TCP, last of the measured robot state
        tcp = proprio[:, robot] * std[robot] + mean[robot]
        world = torch.einsum("bjs,bsk->bjk", logits.softmax(-1), points)
        bodies = torch.arange(self.cfg.geometric_prior, device=points.device)
        at = (PROPRIO_DIM + 10 * bodies)[:, None] + torch.arange(3, device=points.device)  # their x, y, z
        return ((world - tcp[:, None] - mean[at]) / std[at]).flatten(1)

    def estimate(self, features: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Image features (B, F) and the normalised measured robot state (B, PROPRIO_DIM) -> the
        object features (B, object_dim), normalised: the robot part as given, the rest estimated."""
        return torch.cat([proprio, self._estimate(features, proprio)[0]], dim=1)

    def _estimate(
        self, features: torch.Tensor, proprio: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The estimated part (B, object_dim - PROPRIO_DIM) and, with a geometric prior, the slot logits."""
        if self.velocity_estimator is None:
            return self._estimate_from(features, proprio)
        rgb = features[:, : self.rgb_dim]
        out, logits = self._estimate_from(rgb, proprio)
        motion = torch.cat([rgb.detach(), features[:, self.rgb_dim :], proprio], dim=1)
        n = (self.cfg.object_dim - PROPRIO_DIM) // 10  # tracked bodies: (position, quaternion, velocity)
        bodies = out[:, : 10 * n].unflatten(1, (n, 10))
        bodies = torch.cat([bodies[..., :7], self.velocity_estimator(motion).unflatten(1, (n, 3))], -1)
        return torch.cat([bodies.flatten(1), out[:, 10 * n :]], 1), logits

    def _estimate_from(
        self, features: torch.Tensor, proprio: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`_estimate` from the features the estimator and the selector read."""
        inputs = [features, proprio]
        if not self.cfg.geometric_slots:
            return self.estimator(torch.cat(inputs, dim=1)), None
        points = self.plane_points(features, proprio)
        centre = features.new_tensor([0.5, 0.0, 0.1])  # about the workspace's centre, in units of 30 cm
        inputs.append(((points - centre) / 0.3).flatten(1))
        out = self.estimator(torch.cat(inputs, dim=1))
        if not self.cfg.geometric_prior:
            return out, None
        logits = self.select(features, proprio)
        prior = self.prior_positions(points, logits, proprio).view(len(out), -1, 3)
        bodies = out[:, : 10 * self.cfg.geometric_prior].view(len(out), -1, 10)
        position = bodies[..., :3] + prior if self.cfg.geometric_correction else prior  # the MLP corrects it
        bodies = torch.cat([position, bodies[..., 3:]], -1)
        return torch.cat([bodies.flatten(1), out[:, 10 * self.cfg.geometric_prior :]], 1), logits

    def perception_loss(self, b, position_weight: float = 1.0, keypoint_weight: float = 0.0) -> torch.Tensor:
        """Weighted mean squared error of the estimate against a batch's true (normalised) object
        features, clipped to +-OUTLIER_STD: the tracked bodies' positions weigh `position_weight`,
        everything else 1. With `keypoint_weight` (and the batch's `keypoints`), plus that times the
        front keypoints' distance in pixels to where their bodies are (`keypoint_loss`). With a
        geometric prior, plus the cross-entropy of its slot choice against the batch's `slots`."""
        features = self.encode_images(b.rgb, b.motion)
        est, logits = self._estimate(features, b.objects[:, :PROPRIO_DIM])
        truth = b.objects[:, PROPRIO_DIM:].clamp(-OUTLIER_STD, OUTLIER_STD)
        err = (est - truth) ** 2  # (B, object_dim - PROPRIO_DIM)
        weight = torch.ones(err.shape[1], device=err.device, dtype=err.dtype)
        bodies = (self.cfg.object_dim - PROPRIO_DIM) // 10  # the context's few values sit after them
        weight[: 10 * bodies].view(bodies, 10)[:, :3] = position_weight
        loss = (err * weight).mean() / weight.mean()
        if keypoint_weight > 0 and b.keypoints is not None:
            loss = loss + keypoint_weight * self.keypoint_loss(features, b.keypoints, b.keypoint_mask)
        if logits is not None:
            if b.slots is None:
                raise ValueError("a planner with a geometric prior trains on batches naming each body's slot")
            keep = b.slots >= 0  # (B, geometric_prior): bodies the task has a slot for
            if keep.any():
                loss = loss + F.cross_entropy(self.slot_logits(logits)[keep], b.slots[keep])
        return loss

    def keypoints(self, features: torch.Tensor, camera: str = "front") -> torch.Tensor:
        """Image features (B, F) -> a camera's E_rgb keypoints (B, K, 2), x and y in [-1, 1]."""
        k, start = self.cfg.keypoints, self.cfg.cameras.index(camera) * self.rgb_encoders[0].out_dim
        return torch.stack([features[:, start : start + k], features[:, start + k : start + 2 * k]], -1)

    def keypoint_loss(self, features: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Smooth L1 distance in pixels (1 px quadratic) of the E_rgb keypoints from their labels
        (B, cameras, S, 2) where `mask` (B, cameras, S) holds, the cameras in the config's order;
        slots beyond the encoder's keypoints are not trained."""
        points = torch.stack([self.keypoints(features, c) for c in self.cfg.cameras], 1)
        n = min(points.shape[2], labels.shape[2])
        mask = mask[:, :, :n]
        if not mask.any():
            return features.new_zeros(())
        diff = (points[:, :, :n] - labels[:, :, :n]) * (self.cfg.image_size / 2)
        return (
            F.smooth_l1_loss(diff[mask], torch.zeros_like(diff[mask]), beta=1.0, reduction="sum") / mask.sum()
        )

    # --- planning (the state track's MLP) ---------------------------------------------------
    def encode_prefix(
        self,
        objects: torch.Tensor,
        state: torch.Tensor,
        text: torch.Tensor,
        text_mask: torch.Tensor,
        shift: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The planner's conditioning from (estimated) object features; see `StatePlanner`."""
        return self.planner.encode_prefix(objects, state, text, text_mask, shift)

    def condition(self, b) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoded prefix of a batch whose `objects` hold the estimates."""
        return self.encode_prefix(b.objects, b.state, b.text, b.text_mask, b.shift)

    def velocity(
        self, x_t: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
    ) -> torch.Tensor:
        return self.planner.velocity(x_t, t, prefix, pad)


@functools.cache
def _panda_kinematics(device: torch.device):
    """Forward kinematics of the Panda's TCP (see `dsdyn.runtime.rollout`), built once per device."""
    from dsdyn.runtime.rollout import PandaKinematics  # pytorch-kinematics: only planners that need it

    return PandaKinematics(device=str(device))


def build_planner(cfg: PlannerConfig) -> FlowMatching:
    """The planner a config describes (its `inputs` and `head` pick the model)."""
    if cfg.inputs == "state":
        return StatePlanner(cfg)
    if cfg.inputs == "images":
        if cfg.head not in HEADS:
            raise ValueError(f"unknown planner head {cfg.head!r}; one of {', '.join(HEADS)}")
        return EstimatingPlanner(cfg) if cfg.head == "estimate" else FlowPlanner(cfg)
    raise ValueError(f"unknown planner inputs {cfg.inputs!r}; one of {', '.join(INPUTS)}")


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
        self, model: FlowMatching, x: torch.Tensor, t: torch.Tensor, prefix: torch.Tensor, pad: torch.Tensor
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
