"""The Res-Refiner's settings and RLPD's, apart from the networks (no torch until a tensor is asked
for): what train-refiner's configs and a checkpoint's config.json are made of."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

MODES = ("dagger", "rl", "sft", "scratch")
"""dagger: the residual fitted to the scripted expert's labels on the refiner's own online episodes and
on the demonstrations (Ross et al., 2011; train-refiner's default); rl: residual RL (RLPD, the paper's);
sft: the same network fitted to the demonstrations' residual labels alone; scratch: RL of full actions
without a planner."""
SUPERVISED = ("dagger", "sft")
"""The modes fitted to labels (no critic, no reward)."""
REFINER_INPUTS = ("images", "state", "estimate")
"""What a refiner reads beside proprioception: camera images, the simulator's object state, or the image
planner's estimate of it."""


@dataclass(frozen=True)
class RefinerConfig:
    """Everything needed to rebuild a Res-Refiner (saved as the checkpoint's config.json)."""

    mode: str = "dagger"
    """One of MODES."""
    inputs: str = "images"
    """images (cameras and proprioception), state (proprioception and object features, no cameras) or
    estimate (proprioception and the image planner's estimate of the object features, no cameras)."""
    cameras: tuple[str, ...] = ("front", "wrist")
    image_size: int = 32
    """Side of the images the encoder reads; camera frames are area-resized to it once, when observed
    (the cpu preset halves DynBench's 64x64: at full size the 7x7 stem and max-pool were 2/3 of an
    update on 2 cores)."""
    widths: tuple[int, ...] = (8, 16, 32, 64)
    """Channels of the four ResNet-10 stages; the stem has the first (the paper's: 64, 128, 256, 512)."""
    norm_groups: int = 4
    spatial_blocks: int = 8
    """N of the learned spatial embedding."""
    feature_dim: int = 256
    """Per-camera image feature after Dense + LayerNorm + tanh."""
    proprio_dim: int = 64
    state_dim: int = 16
    """Proprioception: measured and commanded joints (7 + 7), measured and commanded gripper (1 + 1);
    on state followed by the object features."""
    action_dim: int = 8
    hidden: int = 256
    """Width of the actor's and each critic's two hidden layers."""
    num_qs: int = 2
    """Critics in the ensemble (RLPD's num_qs)."""
    residual_scale: float = 0.1
    """Largest residual as a fraction of each action dimension's range."""
    act_every: int = 1
    """Control steps each decision of the refiner is held for (1: a new residual every step). Held
    over several steps a residual moves the arm measurably, so its value can be learnt from a sparse
    reward; a one-step deviation at 30 Hz barely changes an episode's outcome."""
    action_low: tuple[float, ...] = (-1.0,) * 8
    action_high: tuple[float, ...] = (1.0,) * 8
    """The environment's action bounds (set by train-refiner from DynBench's spec)."""

    @property
    def bound(self) -> torch.Tensor:
        """Largest |residual| per dimension in env units (residual mode), (A,)."""
        import torch

        return self.residual_scale * (torch.tensor(self.action_high) - torch.tensor(self.action_low))

    @property
    def scale_offset(self) -> tuple[torch.Tensor, torch.Tensor]:
        """u in (-1, 1) maps to `offset + scale * u` in env units."""
        import torch

        low, high = torch.tensor(self.action_low), torch.tensor(self.action_high)
        if self.mode == "scratch":
            return (high - low) / 2, (high + low) / 2
        return self.bound, torch.zeros_like(low)


ALGORITHMS = ("sac", "td3")


@dataclass(frozen=True)
class RLPDConfig:
    """The knobs of RLPD, named as ikostrikov/rlpd names them."""

    lr: float = 3e-4
    discount: float = 0.97
    tau: float = 0.005
    """Polyak rate of the target critic."""
    num_min_qs: int = 2
    """Target critics the minimum is taken over (a random subset of num_qs each update)."""
    init_temperature: float = 0.1
    target_entropy_scale: float = 0.5
    """target_entropy = -scale * action_dim."""
    backup_entropy: bool = True
    bc_weight: float = 0.0
    """Weight of the behaviour-cloning anchor on the offline half, relative to the Q term (TD3+BC's
    1 / alpha, 0.4 there; 0: plain RLPD)."""
    freeze_encoder: bool = False
    """Keep the encoder as it starts (from an sft refiner: the features its actor was fitted on);
    the critic then trains its MLP only."""
    residual_penalty: float = 0.0
    """Weight of the pull of the deterministic residual towards zero (the planner's action), relative
    to the Q term, on every row (0: none)."""
    algorithm: str = "sac"
    """sac (a tanh-Gaussian actor with a learnt temperature) or td3 (a deterministic actor)."""
    exploration_noise: float = 0.2
    """td3: std of the Gaussian noise added to mu(s) while acting, in u units ((-1, 1) spans the bound)."""
    exploration_hold: int = 1
    """td3: steps the exploration noise is held for before it is drawn anew (1: every step)."""
    target_noise: float = 0.2
    """td3: std of the target policy smoothing noise (clipped at 2.5 times itself)."""
    n_step: int = 1
    """Steps per transition of the critic's target (1: one-step TD)."""
    actor_starts: int = 0
    """Updates before the actor's first step (the critic's warm-up)."""
    policy_frequency: int = 1
    """Critic updates per actor update, once the actor has started."""
