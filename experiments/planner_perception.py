"""Can the planner's image pathway locate the target at all? Train only its auxiliary head (the
moving target's position relative to the TCP and its velocity, see `target_state`) through the
planner's own encoders and prefix, without the flow-matching loss, and report the held-out position
error in cm against steps, beside predicting the mean. If this reaches the ~1 cm the expert aligns
to, perception is not what holds the planner back; if it stalls, it is.

    python experiments/planner_perception.py WORK [--encoder keypoints|pool] [--steps 600] [--lr 1e-3]

Uses WORK/flow and WORK/cache as benchmarks/planner_recipe.sh makes them; appends one line to
benchmarks/results/planner_recipe/perception.jsonl.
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

from dsdyn.configs.train_planner import planner_config
from dsdyn.io.planner_data import PlannerData, build_cache
from dsdyn.stages.train_planner import Trainer, _with_flow_spec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("--encoder", default="keypoints")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--every", type=int, default=200)
    args = parser.parse_args()
    flow, cache = args.work / "flow", args.work / "cache"
    cfg = planner_config("cpu", "full", args.encoder, head="transformer", data=(flow,), cache_dir=cache)
    cfg = replace(cfg, model=_with_flow_spec(cfg.model, cfg.data))
    folder = build_cache(cfg.data, cfg.model.cameras, cfg.cache_dir, False, cfg.model.flow_max_speed)
    trainer = Trainer(cfg, PlannerData.open(folder, aux=True), 0, 1)
    model = trainer.model
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=cfg.weight_decay)
    val = np.random.default_rng(1).choice(trainer.val_rows, 512, replace=False)
    zeros = np.zeros(len(val), int)
    curve, start = [], time.perf_counter()

    def held_out_cm() -> tuple[float, float]:
        model.eval()
        with torch.no_grad():
            b = trainer.batch(val, zeros)
            tokens = model.encode_images(b.rgb, b.motion)
            prefix, _ = model.encode_prefix(tokens, b.state, b.text, b.text_mask)
            est = model.aux(prefix).numpy() * trainer.aux_std + trainer.aux_mean
        model.train()
        true = b.aux.numpy() * trainer.aux_std + trainer.aux_mean
        err = np.linalg.norm(est[:, :3] - true[:, :3], axis=1).mean() * 100
        return float(err), float(np.linalg.norm(trainer.aux_mean[:3] - true[:, :3], axis=1).mean() * 100)

    for step in range(args.steps):
        rows, _, gen = trainer.draw(step)
        b = trainer.batch(rows, np.zeros(len(rows), int), augment=gen)
        prefix, _ = model.encode_prefix(model.encode_images(b.rgb, b.motion), b.state, b.text, b.text_mask)
        loss = F.mse_loss(model.aux(prefix), b.aux)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if (step + 1) % args.every == 0 or step + 1 == args.steps:
            err, mean = held_out_cm()
            curve.append({"step": step + 1, "pos_err_cm": err, "mean_predictor_cm": mean})
            print(curve[-1], flush=True)
    result = {
        "encoder": args.encoder,
        "keypoint_stride": cfg.model.keypoint_stride,
        "lr": args.lr,
        "curve": curve,
        "seconds": time.perf_counter() - start,
    }
    path = Path(__file__).parent / "results" / "planner_recipe" / "perception.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
