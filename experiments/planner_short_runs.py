"""Short training runs of the cpu-preset planner with one setting changed, for quick comparisons of
the loss and offline error (not closed-loop success: use the recipe for that).

    python experiments/planner_short_runs.py WORK NAME [--encoder keypoints|pool] [--lr 1e-3] [--steps 400]
        [--aux-weight 1]

Trains on WORK/flow (as made by benchmarks/planner_recipe.sh) into WORK/short/NAME and appends one
line to benchmarks/results/planner_recipe/short_runs.jsonl: final training and validation loss,
validation joint error beside the previous-action baseline, and wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from dsdyn.configs.train_planner import planner_config
from dsdyn.stages import train_planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("name")
    parser.add_argument("--encoder", default="keypoints")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--aux-weight", type=float, default=1.0)
    args = parser.parse_args()
    out = args.work / "short" / args.name
    cfg = planner_config(
        "cpu",
        "full",
        args.encoder,
        head="transformer",
        data=(args.work / "flow",),
        out=out,
        steps=args.steps,
        cache_dir=args.work / "cache",
        overwrite=True,
        lr=args.lr,
        eval_every=args.steps // 2,
        save_every=10**9,
        rollout_every=0,
        warmup_steps=50,
        aux_weight=args.aux_weight,
    )
    if args.aux_weight == 0:
        cfg = replace(cfg, model=replace(cfg.model, aux_dim=0))
    start = time.perf_counter()
    train_planner.run(cfg)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in rows if "val_loss" in r][-1]
    result = {
        "name": args.name,
        "encoder": args.encoder,
        "lr": args.lr,
        "steps": args.steps,
        "aux_weight": args.aux_weight,
        "train_loss": rows[-1]["train_loss"],
        "val_loss": val["val_loss"],
        "val_joint_mae_rad": val["val_joint_mae_rad"],
        "val_joint_mae_previous_rad": val["val_joint_mae_previous_rad"],
        "val_target_pos_err_cm": val.get("val_target_pos_err_cm"),
        "seconds": time.perf_counter() - start,
    }
    path = Path(__file__).parent / "results" / "planner_recipe" / "short_runs.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(result) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
