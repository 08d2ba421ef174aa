"""RLPD (an actor-critic with a critic ensemble, half offline data, high update-to-data ratio) and SFT
updates for the Res-Refiner, written to read as the algorithm does. Batches arrive as tensors; nothing
here knows about environments or files.

Transitions are n-step (`n_step`): r is the discounted sum of the rewards on the way and the next
value is discounted by discount ** n, or not counted where the episode terminated (`Batch.discount`).

SAC (`algorithm="sac"`, RLPD's own):
Critic: y = r + discount_n * (min over a random `num_min_qs` of the target critics of
Q'(s', u') - alpha * log pi(u' | s')), u' ~ pi(s'); loss = mean over the ensemble of (Q(s, u) - y)^2.
Actor: minimise alpha * log pi(u | s) - mean over the ensemble of Q(s, u), u ~ pi(s).
Temperature: minimise -alpha * (log pi(u | s) + target_entropy), target_entropy = -|A| / 2.

TD3 (`algorithm="td3"`, ResFiT's choice for residuals on a frozen base): the actor is deterministic,
mu(s) = tanh(mean(s)); it explores with fixed Gaussian noise while acting (`exploration_noise`).
Critic: y = r + discount_n * min over the subset of Q'(s', clip(mu(s') + clip(noise))), the noise
target policy smoothing (`target_noise`). Actor: minimise -mean over the ensemble of Q(s, mu(s)).

Both: the actor's first step waits `actor_starts` updates (the critic learns what the planner's own
actions are worth before the residual moves: a residual that starts at zero stays the planner until
then), and then steps every `policy_frequency` updates.
With bc_weight > 0 the actor loss also pulls the deterministic action towards the expert's labels on
the batch's labelled rows (TD3+BC's anchor, scaled by mean |Q| so the weight does not depend on the
size of the returns): + bc_weight * mean|Q| * |tanh(mean(s)) - u_label|^2. The demonstrations' rows
are labelled with their residual labels; with train-refiner's success labels, so is every step of a
successful online episode (with the u it took: filtered BC).
With residual_penalty > 0 it pulls the deterministic action towards zero, the planner's own action,
on every row: + residual_penalty * mean|Q| * |tanh(mean(s))|^2. With a sparse reward dQ/du is tiny
and noisy, and Adam's steps do not shrink with it: without the pull a deterministic actor walks to the
bound on every dimension before the critic knows anything.
The actor reads detached encoder features; the target critic (with its encoder) is a Polyak average.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from dsdyn.models.augment import draw_shifts, shift_images
from dsdyn.models.refiner import Refiner
from dsdyn.models.refiner_config import ALGORITHMS, RLPDConfig


@dataclass
class Batch:
    """Transitions, on the learner's device. Images (B, n, S, S, 3) uint8, already shifted (DrQ)."""

    images: torch.Tensor
    state: torch.Tensor  # (B, state_dim)
    planned: torch.Tensor  # (B, A) the planner's action (zeros in scratch mode)
    u: torch.Tensor  # (B, A) the refiner's action in (-1, 1)
    reward: torch.Tensor  # (B,) discounted sum of the n steps' rewards
    discount: torch.Tensor  # (B,) factor on the next value: discount ** n, 0 where the episode terminated
    next_images: torch.Tensor
    next_state: torch.Tensor
    next_planned: torch.Tensor
    offline: torch.Tensor | None = None  # (B,) bool, True for rows drawn from the demonstrations
    label: torch.Tensor | None = None  # (B, A) an expert's u for the row, NaN where there is none
    """Without labels, the offline rows' u are their labels."""


class Learner:
    """The refiner, its target critic, temperature and optimisers."""

    def __init__(self, model: Refiner, cfg: RLPDConfig, device: torch.device):
        if not 1 <= cfg.num_min_qs <= model.cfg.num_qs:
            raise ValueError(f"num_min_qs must be in 1..num_qs ({model.cfg.num_qs}), got {cfg.num_min_qs}")
        if cfg.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {cfg.algorithm!r}; valid: {', '.join(ALGORITHMS)}")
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
        self.updates = 0
        """Updates so far (saved with the resume state: when the actor is due depends on it)."""

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp().detach()

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critic": self.critic_opt, "actor": self.actor_opt, "alpha": self.alpha_opt}

    def critic_target(self, b: Batch, generator: torch.Generator) -> torch.Tensor:
        """y (B,): the n steps' reward plus the discounted value of the state they end in, under the
        target critic (SAC: soft value; TD3: at the smoothed target action)."""
        with torch.no_grad():
            feats = self.target.encoder(b.next_images, b.next_state)
            if self.cfg.algorithm == "td3":
                mu = self.model.actor.mode(feats, b.next_planned)
                sigma = self.cfg.target_noise
                noise = torch.randn(mu.shape, generator=generator, device=mu.device) * sigma
                u_next = (mu + noise.clamp(-2.5 * sigma, 2.5 * sigma)).clamp(-1.0, 1.0)
            else:
                u_next, log_prob = self.model.actor.sample(feats, b.next_planned, generator)
            q_next = self.target.critic(feats, b.next_planned, u_next)  # (Q, B)
            subset = torch.randperm(len(q_next), generator=generator, device=q_next.device)
            q_next = q_next[subset[: self.cfg.num_min_qs]].min(0).values
            if self.cfg.algorithm == "sac" and self.cfg.backup_entropy:
                q_next = q_next - self.alpha * log_prob
            return b.reward + b.discount * q_next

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
        """One actor step (SAC: and a temperature step) on detached features of the batch (as
        DrQ-v2: the encoder's state before this update's critic step)."""
        if self.cfg.algorithm == "td3":
            q = self.model.critic(feats, b.planned, self.model.actor.mode(feats, b.planned)).mean(0)
            bc = self.bc_term(b, feats, q)
            actor_loss = -q.mean() + bc
            self._step(self.actor_opt, actor_loss)
            return {"actor_loss": float(actor_loss.detach()), "bc": float(bc.detach())}
        u, log_prob = self.model.actor.sample(feats, b.planned, generator)
        q = self.model.critic(feats, b.planned, u).mean(0)
        bc = self.bc_term(b, feats, q)
        actor_loss = (self.alpha * log_prob - q).mean() + bc
        self._step(self.actor_opt, actor_loss)
        alpha_loss = -(self.log_alpha.exp() * (log_prob.detach() + self.target_entropy)).mean()
        self._step(self.alpha_opt, alpha_loss)
        return {
            "actor_loss": float(actor_loss.detach()),
            "alpha": float(self.alpha),
            "entropy": float(-log_prob.detach().mean()),
            "bc": float(bc.detach()),
        }

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        self.model.critic.zero_grad(set_to_none=True)  # an actor loss reaches it; the critic step clears

    def bc_term(self, b: Batch, feats: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """The actor's anchors, scaled by mean|Q|: bc_weight times the squared error of the
        deterministic action against the labels of the batch's labelled rows (see `_labelled`), plus
        residual_penalty times its square on every row (0 without weights)."""
        cfg, zero = self.cfg, torch.zeros((), device=feats.device)
        if cfg.bc_weight == 0.0 and cfg.residual_penalty == 0.0:
            return zero
        u = self.model.actor.mode(feats, b.planned)
        scale = q.detach().abs().mean()
        term = cfg.residual_penalty * scale * u.pow(2).mean() if cfg.residual_penalty else zero
        rows, target = _labelled(b)
        if cfg.bc_weight and rows is not None and bool(rows.any()):
            term = term + cfg.bc_weight * scale * F.mse_loss(u[rows], target[rows])
        return term

    def update(self, batches: list[Batch], generator: torch.Generator) -> dict[str, float]:
        """One RLPD step: a critic update per batch (utd_ratio of them), then the actor's update when
        it is due (after `actor_starts` updates, every `policy_frequency`)."""
        self.model.train()
        for b in batches:
            info, feats = self.update_critic(b, generator)
        self.updates += 1
        due = self.updates > self.cfg.actor_starts and self.updates % self.cfg.policy_frequency == 0
        if due:
            info.update(self.update_actor(batches[-1], feats, generator))
        return info


def _labelled(b: Batch) -> tuple[torch.Tensor | None, torch.Tensor]:
    """Which rows carry a label (B,) and the labels (B, A): the expert's where given, else the offline
    rows' own u."""
    if b.label is None:
        return b.offline, b.u
    rows = ~torch.isnan(b.label).any(-1)
    return rows, torch.nan_to_num(b.label)


def sft_loss(model: Refiner, b: Batch) -> torch.Tensor:
    """Supervised residual learning: the actor's deterministic output against the labels of the
    batch's labelled rows (an expert's, NaN where there is none; without labels every row's own u;
    the encoder learns through this loss too, there is no critic)."""
    if b.label is None:
        return F.mse_loss(model.actor.mode(model.encoder(b.images, b.state), b.planned), b.u)
    rows = ~torch.isnan(b.label).any(-1)
    u = model.actor.mode(model.encoder(b.images[rows], b.state[rows]), b.planned[rows])
    return F.mse_loss(u, b.label[rows])


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """DrQ augmentation: shift each image (B, n, S, S, 3) by up to `pad` pixels each way, edges
    replicated; each sample and camera draws its own shift."""
    if pad == 0 or images.shape[1] == 0:  # no shift, or no cameras (a refiner on state)
        return images
    b, n = images.shape[:2]
    return shift_images(images, draw_shifts(b * n, pad, generator, images.device))
