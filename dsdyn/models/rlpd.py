"""RLPD (SAC with a critic ensemble, half offline data, high update-to-data ratio) and SFT updates for
the Res-Refiner, written to read as the algorithm does. Batches arrive as tensors; nothing here knows
about environments or files.

Critic: y = r + discount * (1 - done) * (min over a random `num_min_qs` of the target critics of
Q'(s', u') - alpha * log pi(u' | s')), u' ~ pi(s'); loss = mean over the ensemble of (Q(s, u) - y)^2.
Actor: minimise alpha * log pi(u | s) - mean over the ensemble of Q(s, u), u ~ pi(s).
Temperature: minimise -alpha * (log pi(u | s) + target_entropy), target_entropy = -|A| / 2.
With bc_weight > 0 the actor loss also pulls the deterministic action towards the demonstrations'
residual labels on the batch's offline half (TD3+BC's anchor, scaled by mean |Q| so the weight does
not depend on the size of the returns): + bc_weight * mean|Q| * |tanh(mean(s)) - u_demo|^2.
The actor reads detached encoder features; the target critic (with its encoder) is a Polyak average.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from dsdyn.models.augment import draw_shifts, shift_images
from dsdyn.models.refiner import Refiner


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


@dataclass
class Batch:
    """Transitions, on the learner's device. Images (B, n, S, S, 3) uint8, already shifted (DrQ)."""

    images: torch.Tensor
    state: torch.Tensor  # (B, state_dim)
    planned: torch.Tensor  # (B, A) the planner's action (zeros in scratch mode)
    u: torch.Tensor  # (B, A) the refiner's action in (-1, 1)
    reward: torch.Tensor  # (B,)
    done: torch.Tensor  # (B,) 1 where the episode terminated (not on time-outs)
    next_images: torch.Tensor
    next_state: torch.Tensor
    next_planned: torch.Tensor
    offline: torch.Tensor | None = None  # (B,) bool, True for rows drawn from the demonstrations


class Learner:
    """The refiner, its target critic, temperature and optimisers."""

    def __init__(self, model: Refiner, cfg: RLPDConfig, device: torch.device):
        if not 1 <= cfg.num_min_qs <= model.cfg.num_qs:
            raise ValueError(f"num_min_qs must be in 1..num_qs ({model.cfg.num_qs}), got {cfg.num_min_qs}")
        self.model, self.cfg, self.device = model, cfg, device
        self.target = copy.deepcopy(model).requires_grad_(False)
        self.log_alpha = torch.tensor(float(torch.log(torch.tensor(cfg.init_temperature))), device=device)
        self.log_alpha.requires_grad_(True)
        self.target_entropy = -cfg.target_entropy_scale * model.cfg.action_dim
        if cfg.freeze_encoder:
            model.encoder.requires_grad_(False)
        encoder_params = [] if cfg.freeze_encoder else list(model.encoder.parameters())
        critic_params = encoder_params + list(model.critic.parameters())
        self.critic_opt = torch.optim.Adam(critic_params, lr=cfg.lr)
        self.actor_opt = torch.optim.Adam(model.actor.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp().detach()

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critic": self.critic_opt, "actor": self.actor_opt, "alpha": self.alpha_opt}

    def critic_target(self, b: Batch, generator: torch.Generator) -> torch.Tensor:
        """y (B,): reward plus the discounted soft value of the next state under the target critic."""
        with torch.no_grad():
            feats = self.target.encoder(b.next_images, b.next_state)
            u_next, log_prob = self.model.actor.sample(feats, b.next_planned, generator)
            q_next = self.target.critic(feats, b.next_planned, u_next)  # (Q, B)
            subset = torch.randperm(len(q_next), generator=generator, device=q_next.device)
            q_next = q_next[subset[: self.cfg.num_min_qs]].min(0).values
            if self.cfg.backup_entropy:
                q_next = q_next - self.alpha * log_prob
            return b.reward + self.cfg.discount * (1.0 - b.done) * q_next

    def update_critic(self, b: Batch, generator: torch.Generator) -> tuple[dict[str, float], torch.Tensor]:
        """One critic step; also returns the batch's encoder features, detached, for the actor."""
        y = self.critic_target(b, generator)
        feats = self.model.encoder(b.images, b.state)
        q = self.model.critic(feats, b.planned, b.u)  # (Q, B)
        loss = F.mse_loss(q, y.expand_as(q))
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        with torch.no_grad():
            for p, tp in zip(self.model.encoder.parameters(), self.target.encoder.parameters()):
                tp.lerp_(p, self.cfg.tau)  # (a frozen encoder and its target stay equal)
            for p, tp in zip(self.model.critic.parameters(), self.target.critic.parameters()):
                tp.lerp_(p, self.cfg.tau)
        return {"critic_loss": float(loss.detach()), "q": float(q.detach().mean())}, feats.detach()

    def update_actor(self, b: Batch, feats: torch.Tensor, generator: torch.Generator) -> dict[str, float]:
        """One actor and temperature step on detached features of the batch (as DrQ-v2: the
        encoder's state before this update's critic step)."""
        u, log_prob = self.model.actor.sample(feats, b.planned, generator)
        q = self.model.critic(feats, b.planned, u).mean(0)
        actor_loss = (self.alpha * log_prob - q).mean()
        bc = self.bc_term(b, feats, q)
        actor_loss = actor_loss + bc
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        alpha_loss = -(self.log_alpha.exp() * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        self.model.critic.zero_grad(set_to_none=True)  # the actor loss reached it; the critic step clears
        return {
            "actor_loss": float(actor_loss.detach()),
            "alpha": float(self.alpha),
            "entropy": float(-log_prob.detach().mean()),
            "bc": float(bc.detach()),
        }

    def bc_term(self, b: Batch, feats: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """bc_weight * mean|Q| * the squared error of the deterministic action against the labels of
        the batch's offline rows (0 without a weight or offline rows)."""
        if self.cfg.bc_weight == 0.0 or b.offline is None or not bool(b.offline.any()):
            return torch.zeros((), device=feats.device)
        rows = b.offline
        u = self.model.actor.mode(feats[rows], b.planned[rows])
        return self.cfg.bc_weight * q.detach().abs().mean() * F.mse_loss(u, b.u[rows])

    def update(self, batches: list[Batch], generator: torch.Generator) -> dict[str, float]:
        """One RLPD step: a critic update per batch (utd_ratio of them), then one actor update."""
        self.model.train()
        for b in batches:
            info, feats = self.update_critic(b, generator)
        info.update(self.update_actor(batches[-1], feats, generator))
        return info


def sft_loss(model: Refiner, b: Batch) -> torch.Tensor:
    """Supervised residual learning: the actor's deterministic output against the labelled u (the
    encoder learns through this loss too; there is no critic)."""
    return F.mse_loss(model.actor.mode(model.encoder(b.images, b.state), b.planned), b.u)


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """DrQ augmentation: shift each image (B, n, S, S, 3) by up to `pad` pixels each way, edges
    replicated; each sample and camera draws its own shift."""
    if pad == 0 or images.shape[1] == 0:  # no shift, or no cameras (a refiner on state)
        return images
    b, n = images.shape[:2]
    return shift_images(images, draw_shifts(b * n, pad, generator, images.device))
