"""How precisely can a small image encoder locate the moving target, trained on that alone?

A standalone probe (no flow matching, no transformer): per camera an encoder, an MLP head on the
encoders' features and the commanded state, regressed onto the moving target's position relative to
the TCP and its absolute position (privileged state from the demonstrations), batch 64, AdamW 1e-3
with warm-up and cosine decay, DrQ shift. The held-out error (cm, 1024 frames of held-out episodes)
against steps says how many CPU steps perception needs before a planner could use it; compare with
what the policy tolerates (experiments/results/perception_tolerance.md).

    python experiments/perception_encoders.py CACHE ENCODER STEPS CAMERAS [SHIFT]

CACHE: a train-planner cache folder (WORK/cache/<key> as benchmarks/planner_recipe.sh makes it);
ENCODER: kp4 (the planner's keypoints, quarter-resolution maps), kp2 (its half-resolution option),
fine (three 3x3 convs, maps at half resolution:
the estimating planner's `SpatialSoftmax`), pix (a per-pixel MLP, full resolution);
CAMERAS: front,wrist. Appends one line to benchmarks/results/planner_recipe/perception_encoders.jsonl.
"""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from dsdyn.io.episodes import read_episode
from dsdyn.models.planner import KeypointTokens, SpatialSoftmax, soft_argmax

torch.manual_seed(0)
torch.set_num_threads(2)
C = Path(sys.argv[1])
meta = json.loads((C / "meta.json").read_text())
rgb = np.load(C / "rgb.npy", mmap_mode="r")
aux = np.load(C / "aux.npy")
state = np.load(C / "state.npy")
epi = np.load(C / "episode.npy")
kind, steps, cams = sys.argv[2], int(sys.argv[3]), sys.argv[4].split(",")
cam_idx = [meta["cameras"].index(c) for c in cams]
ee = np.zeros((len(aux), 3), np.float32)
for e in meta["episodes"]:  # the TCP of every frame (not in the cache), for the absolute target
    ee[e["start"] : e["start"] + e["length"]] = read_episode(Path(e["file"]), images=False).state["ee_pos"]
absp = aux[:, :3] + ee
rel = aux[:, :3]
n_ep = len(meta["episodes"])
rng = np.random.default_rng(0)
val_ep = set(rng.choice(n_ep, n_ep // 10, replace=False).tolist())
is_val = np.array([e in val_ep for e in epi])
tr_rows, va_rows = np.where(~is_val)[0], np.where(is_val)[0]
va_rows = rng.choice(va_rows, 1024, replace=False)
print("loading rgb", flush=True)
t0 = time.time()
RGB = np.ascontiguousarray(rgb[:, cam_idx])
print("loaded", time.time() - t0, flush=True)
tgt = np.concatenate([rel, absp], 1)
mu, sd = tgt[tr_rows].mean(0), tgt[tr_rows].std(0)
smu, ssd = state[tr_rows].mean(0), state[tr_rows].std(0) + 1e-6


class Pix(nn.Module):
    """Per-pixel MLP (1x1 convs, receptive field one pixel) -> K full-resolution maps -> spatial softmax."""

    def __init__(self, k=16, w=16):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(5, w, 1), nn.GELU(), nn.Conv2d(w, w, 1), nn.GELU())
        self.att = nn.Conv2d(w, k, 1)

    def forward(self, x):
        p, ex, ey = soft_argmax(self.att(self.net(KeypointTokens.with_coords(x))))
        peak = p.amax(-1)
        return torch.cat([ex, ey, peak.log() / 8], 1)


class KP(nn.Module):
    def __init__(self, stride):
        super().__init__()
        self.kp = KeypointTokens(3, 16, 64, 16, stride)

    def forward(self, x):
        return self.kp.points(x).flatten(1)


def enc():
    return {
        "kp4": lambda: KP(4),
        "kp2": lambda: KP(2),
        "fine": lambda: SpatialSoftmax(3, 16, 16),  # the estimating planner's encoder
        "pix": lambda: Pix(),
    }[kind]()


encs = nn.ModuleList(enc() for _ in cams)
with torch.no_grad():
    fdim = sum(e(torch.zeros(1, 3, 64, 64)).shape[1] for e in encs)
head = nn.Sequential(nn.Linear(fdim + 8, 256), nn.GELU(), nn.Linear(256, 256), nn.GELU(), nn.Linear(256, 6))
model = nn.ModuleDict({"e": encs, "h": head})
opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)


def fwd(rows, shift=0):
    x = torch.from_numpy(RGB[rows]).float().div(255).permute(0, 1, 4, 2, 3)
    feats = []
    for i, e in enumerate(encs):
        xi = x[:, i]
        if shift:
            pad = F.pad(xi, (shift,) * 4, mode="replicate")
            dx, dy = np.random.randint(0, 2 * shift + 1, 2)
            xi = pad[:, :, dy : dy + 64, dx : dx + 64]
        feats.append(e(xi))
    s = torch.from_numpy((state[rows] - smu) / ssd).float()
    return head(torch.cat(feats + [s], 1))


def evaluate():
    model.eval()
    with torch.no_grad():
        out = torch.cat([fwd(va_rows[i : i + 256]) for i in range(0, len(va_rows), 256)]).numpy() * sd + mu
    model.train()
    t = tgt[va_rows]
    return {
        "rel_cm": float(np.linalg.norm(out[:, :3] - t[:, :3], axis=1).mean() * 100),
        "abs_cm": float(np.linalg.norm(out[:, 3:] - t[:, 3:], axis=1).mean() * 100),
        "rel_mean_cm": float(np.linalg.norm(mu[:3] - t[:, :3], axis=1).mean() * 100),
    }


T = torch.from_numpy((tgt - mu) / sd).float()
t0 = time.time()
curve = []
shift = int(sys.argv[5]) if len(sys.argv) > 5 else 0
for step in range(1, steps + 1):
    rows = np.sort(rng.choice(tr_rows, 64, replace=False))
    lr = 1e-3 * min(1, step / 100) * (0.5 * (1 + math.cos(math.pi * step / steps)))
    for g in opt.param_groups:
        g["lr"] = lr
    loss = F.mse_loss(fwd(rows, shift), T[rows])
    opt.zero_grad()
    loss.backward()
    opt.step()
    if step % 500 == 0 or step == steps:
        r = {
            "step": step,
            "loss": float(loss.detach()),
            "s_per_step": (time.time() - t0) / step,
            **evaluate(),
        }
        curve.append(r)
        print(r, flush=True)
out = {"kind": kind, "cams": cams, "steps": steps, "shift": shift, "curve": curve}
RESULT = Path(__file__).parent / "results" / "planner_recipe" / "perception_encoders.jsonl"
with open(RESULT, "a") as f:
    f.write(json.dumps(out) + "\n")
