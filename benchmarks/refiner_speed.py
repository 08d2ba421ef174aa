"""Res-Refiner speed on the CPU: one RLPD update, part by part, beside a bare PyTorch SAC update of the
same sizes, and one refiner step at batch 1.

    python benchmarks/refiner_speed.py [--iters 50] [--presets debug,cpu,state,estimate] [--threads 2]
        [--planner PLANNER] [--out FILE.json]

`state` is the latency study's refiner (`refiner_config("cpu", "rl", "state")`), timed at batch 256 and
at its own batch size; the pixel presets at theirs; `estimate` is train-refiner's default recipe on the
default image planner (`refiner_config("cpu", inputs="estimate")`: DAgger, the state network on the
perception's estimates), its step with the perception of PLANNER (an estimate-head planner) when given,
else with a perception that costs nothing (the refiner's own part). For every row:

- update: the real `Learner.update` (critic step with the target's value, actor and temperature step),
  with the batch on hand; `batch` is what train-refiner spends drawing it from two replay buffers
  (RLPD's symmetric sampling, n-step sums, DrQ shift) and making tensors of it.
- parts: the critic target, the critic step, the actor step, timed alone on the same batch.
- supervised: one DAgger / SFT step (the refiner fitted to labelled rows), on the same batch: the
  update of the default recipe.
- bare: a plain SAC update written as cleanrl writes it (nn.Sequential networks of the refiner's widths,
  an encoder MLP shared by actor and critics on state, two critics, a Polyak loop), on the same batch:
  the reference the state refiner's update is measured against (goal: at most 1.3x).

Goals on 2 cores: the state update within 1.3x of bare SAC; the pixel (cpu) update at most 80 ms at
batch 256; a refiner step at most 3 ms. Saves benchmarks/results/refiner_speed.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import dsdyn
from dsdyn.configs.train_refiner import REFINER_PRESETS, refiner_config
from dsdyn.io.replay import ReplayBuffer, sample_mixed
from dsdyn.models.inputs import OBJECT_DIM
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
from dsdyn.models.refiner import Refiner, StateEncoder
from dsdyn.models.rlpd import Batch, Learner, random_shift, sft_loss

RESULTS = Path(__file__).parent / "results"


def filled_buffer(cfg, rows: int, rng: np.random.Generator) -> ReplayBuffer:
    """A replay buffer of `rows` random rows in episodes of 200 steps."""
    shape = (len(cfg.cameras), cfg.image_size, cfg.image_size, 3)
    buf = ReplayBuffer(rows + rows // 200 + 2, shape, cfg.state_dim, 8)  # a row more per episode

    def obs():
        images = rng.integers(0, 256, shape, np.uint8)
        return images, rng.standard_normal(cfg.state_dim).astype(np.float32), np.zeros(8, np.float32)

    buf.start(*obs())
    for i in range(rows - 1):
        end = i % 200 == 199
        buf.step(rng.uniform(-1, 1, 8), float(end), end, *obs())
        if end and i < rows - 2:
            buf.start(*obs())
    return buf


def draw(offline, online, rng, gen, batch_size: int, pad: int, n_step: int) -> Batch:
    """train-refiner's `RefinerRun.batch`, on these buffers."""
    raw = sample_mixed(offline, online, rng, batch_size, 0.5, n_step, 0.97)
    t = {k: torch.as_tensor(v) for k, v in raw.items()}
    for k in ("images", "next_images"):
        t[k] = random_shift(t[k], pad, gen)
    return Batch(**t)


class BareSAC:
    """SAC as cleanrl's sac_continuous_action.py reads, at the refiner's sizes: the reference."""

    def __init__(self, model: Refiner):
        cfg = model.cfg
        h, f = cfg.hidden, model.encoder.out_dim
        self.pixels = cfg.inputs == "images"

        def encoder() -> nn.Module:  # the refiner's encoder architecture, as a plain module
            return Refiner(cfg).encoder if self.pixels else StateEncoder(cfg).net

        def q() -> nn.Module:
            return nn.Sequential(
                nn.Linear(f + 16, h), nn.LayerNorm(h), nn.ReLU(), nn.Linear(h, h), nn.LayerNorm(h), nn.ReLU(),
                nn.Linear(h, 1),
            )  # fmt: skip

        self.enc, self.q1, self.q2 = encoder(), q(), q()
        self.actor = nn.Sequential(
            nn.Linear(f + 8, h), nn.LayerNorm(h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 16)
        )
        self.targets = [self._copy(m) for m in (self.enc, self.q1, self.q2)]
        self.q_opt = torch.optim.Adam([*self.enc.parameters(), *self.q1.parameters(), *self.q2.parameters()])
        self.a_opt = torch.optim.Adam(self.actor.parameters())
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha])

    @staticmethod
    def _copy(m: nn.Module) -> nn.Module:
        import copy

        return copy.deepcopy(m).requires_grad_(False)

    def feats(self, enc, b_images, b_state):
        return enc(b_images, b_state) if self.pixels else enc(b_state)

    def pi(self, feats, planned):
        mean, log_std = self.actor(torch.cat([feats, planned], -1)).chunk(2, -1)
        std = log_std.clamp(-10, 2).exp()
        pre = mean + std * torch.randn_like(mean)
        u = torch.tanh(pre)
        log_prob = (torch.distributions.Normal(mean, std).log_prob(pre) - torch.log(1 - u**2 + 1e-6)).sum(-1)
        return u, log_prob

    def update(self, b: Batch) -> None:
        with torch.no_grad():
            nf = self.feats(self.targets[0], b.next_images, b.next_state)
            un, lp = self.pi(nf, b.next_planned)
            x = torch.cat([nf, b.next_planned, un], -1)
            qn = torch.min(self.targets[1](x), self.targets[2](x)).squeeze(-1) - self.log_alpha.exp() * lp
            y = b.reward + b.discount * qn
        f = self.feats(self.enc, b.images, b.state)
        x = torch.cat([f, b.planned, b.u], -1)
        loss = F.mse_loss(self.q1(x).squeeze(-1), y) + F.mse_loss(self.q2(x).squeeze(-1), y)
        self.q_opt.zero_grad()
        loss.backward()
        self.q_opt.step()
        f = f.detach()
        u, lp = self.pi(f, b.planned)
        x = torch.cat([f, b.planned, u], -1)
        a_loss = (self.log_alpha.exp().detach() * lp - torch.min(self.q1(x), self.q2(x)).squeeze(-1)).mean()
        self.a_opt.zero_grad()
        a_loss.backward()
        self.a_opt.step()
        alpha_loss = -(self.log_alpha.exp() * (lp.detach() - 4.0)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            for m, t in zip((self.enc, self.q1, self.q2), self.targets):
                for p, tp in zip(m.parameters(), t.parameters()):
                    tp.data.copy_(0.005 * p.data + 0.995 * tp.data)


def timed(fn, iters: int) -> list[float]:
    for _ in range(3):
        fn()
    out = []
    for _ in range(iters):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def ms(times: list[float]) -> float:
    return 1e3 * float(np.median(times))


def supervised_step(model: Refiner, learner: Learner, b: Batch) -> None:
    """train-refiner's `RefinerRun.sft_step` on a batch on hand."""
    model.train()
    loss = sft_loss(model, b)
    learner.actor_opt.zero_grad(set_to_none=True)
    learner.critic_opt.zero_grad(set_to_none=True)
    loss.backward()
    learner.actor_opt.step()
    learner.critic_opt.step()


def step_observation(cfg, planner) -> tuple[dict, object]:
    """An observation the refiner steps on, and its perception (None unless it reads estimates): the
    planner's, on a DynBench frame with zero flow, or a free one without a planner."""
    obs = {c: np.random.default_rng(0).integers(0, 256, (64, 64, 3), np.uint8) for c in cfg.cameras}
    obs.update(qpos=np.zeros(7, np.float32), qtarget=np.zeros(7, np.float32))
    obs.update(gripper=np.ones(1, np.float32), gripper_cmd=np.ones(1, np.float32))
    if cfg.inputs == "state":  # one tracked body, no context
        obs.update(ee_pos=np.zeros(3, np.float32), privileged=np.zeros(10, np.float32))
        obs.update(context=np.zeros(0, np.float32))
    if cfg.inputs != "estimate":
        return obs, None
    if planner is None:
        obs.update(ee_pos=np.zeros(3, np.float32))
        return obs, lambda o: np.zeros(OBJECT_DIM, np.float32)
    from dsdyn.dynbench.env import DynBenchEnv

    env = DynBenchEnv("conveyor_pick", image_size=planner.cfg.image_size, cameras=planner.cfg.cameras)
    frame, _ = env.reset(seed=0)
    flow = {c: np.zeros((*frame[c].shape[:2], 2), np.float32) for c in planner.cfg.cameras}
    return dict(frame, flow=flow), planner.estimate_objects


def measure(name: str, run, batch_size: int, iters: int, planner=None) -> dict:
    """One row: update, batch assembly, the update's parts, the supervised step, bare SAC, and the
    batch-1 step (with the perception of `planner` for a refiner on estimates)."""
    cfg = run.model
    torch.manual_seed(0)
    model = Refiner(cfg)
    learner = Learner(model, run.rlpd, torch.device("cpu"))
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    offline, online = filled_buffer(cfg, 2000, rng), filled_buffer(cfg, 4000, rng)
    b = draw(offline, online, rng, gen, batch_size, run.drq_pad, run.rlpd.n_step)
    update = timed(lambda: learner.update([b], gen), iters)
    batch = timed(lambda: draw(offline, online, rng, gen, batch_size, run.drq_pad, run.rlpd.n_step), iters)
    feats = model.encoder(b.images, b.state).detach()
    parts = {
        "critic_target_ms": ms(timed(lambda: learner.critic_target(b, gen), iters)),
        "critic_step_ms": ms(timed(lambda: learner.update_critic(b, gen), iters)),
        "actor_step_ms": ms(timed(lambda: learner.update_actor(b, feats, gen), iters)),
    }
    supervised = ms(timed(lambda: supervised_step(model, learner, b), iters))
    bare = BareSAC(model)
    bare_ms = ms(timed(lambda: bare.update(b), iters))
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # what the runtime uses for batch-1 work
    obs, perception = step_observation(cfg, planner)
    policy = RefinerPolicy(model, perception=perception)
    step = timed(lambda: policy.residual(obs, np.zeros(8, np.float32)), 200)
    torch.set_num_threads(torch_threads)
    row = {
        "batch_size": batch_size,
        "algorithm": run.rlpd.algorithm,
        "update_ms_median": ms(update),
        "update_ms_p90": 1e3 * float(np.percentile(update, 90)),
        "batch_ms_median": ms(batch),
        **parts,
        "supervised_step_ms_median": supervised,
        "bare_sac_ms_median": bare_ms,
        "update_over_bare": ms(update) / bare_ms,
        "step_ms_median": ms(step),
        "step_ms_p99": 1e3 * float(np.percentile(step, 99)),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    print(name, json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in row.items()}))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iters", type=int, default=50)
    parser.add_argument("--presets", default="debug,cpu,state,estimate")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--planner", type=Path, help="an estimate-head planner: the estimate row's perception"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "refiner_speed.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    planner = None
    if args.planner is not None:
        from dsdyn.io.checkpoints import load_planner

        planner = PlannerPolicy(*load_planner(args.planner))
    rows = {}
    for preset in args.presets.split(","):
        if preset == "state":
            run = refiner_config("cpu", "rl", "state")
            rows["state_b256"] = measure("state_b256", run, 256, args.iters)
            rows["state"] = measure("state", run, run.batch_size, args.iters)
            td3 = replace(run, rlpd=replace(run.rlpd, algorithm="td3"))
            rows["state_td3"] = measure("state_td3", td3, run.batch_size, args.iters)
        elif preset == "estimate":  # train-refiner's default recipe on the default planner
            run = refiner_config("cpu", inputs="estimate")
            rows["estimate"] = measure("estimate", run, run.batch_size, args.iters, planner)
            rows["estimate"]["perception"] = str(args.planner) if planner else "none (the refiner alone)"
        else:
            run = REFINER_PRESETS[preset]
            rows[preset] = measure(preset, run, run.batch_size, args.iters)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "refiner_speed",
        "machine": "2 CPU cores, no GPU",
        "threads": args.threads,
        "torch": torch.__version__,
        "dsdyn": dsdyn.__version__,
        "goals": {"state_update_over_bare": 1.3, "cpu_update_ms": 80, "step_ms": 3},
        "presets": rows,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
