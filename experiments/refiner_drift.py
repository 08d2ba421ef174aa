"""How far an RL refiner started from another (an sft one, `train-refiner --init-from`) moved from it, on
observations of the RL run's own replay buffer: the relative change of the encoder's features, the
mean |u| of each, and each actor read on the other's features (does the start's actor still fit the
new features? does the new actor still fit the old ones?).

    python experiments/refiner_drift.py START RUN [--rows 512] [--out JSON]

START and RUN are train-refiner output folders; RUN's `resume/online.npz` gives the observations.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_refiner


def drift(start: Path, run: Path, rows: int = 512, seed: int = 0) -> dict:
    a, _ = load_refiner(start)
    b, _ = load_refiner(run)
    buffer = np.load(Path(run) / "resume" / "online.npz")
    valid = np.flatnonzero(buffer["valid"])
    idx = np.sort(np.random.default_rng(seed).choice(valid, min(rows, len(valid)), replace=False))
    images, state, planned = (torch.as_tensor(buffer[k][idx]) for k in ("images", "state", "planned"))
    with torch.no_grad():
        fa, fb = a.encoder(images, state), b.encoder(images, state)
        ua, ub = a.actor.mode(fa, planned), b.actor.mode(fb, planned)
        a_on_b, b_on_a = a.actor.mode(fb, planned), b.actor.mode(fa, planned)

    def mean_abs(x: torch.Tensor) -> float:
        return float(x.abs().mean())

    return {
        "rows": len(idx),
        "feature_change": float((fb - fa).norm() / fa.norm()),
        "u_abs": {"start": mean_abs(ua), "run": mean_abs(ub)},
        "u_change": mean_abs(ub - ua),
        "start_actor_on_run_features_error": mean_abs(a_on_b - ua),
        "run_actor_on_start_features_error": mean_abs(b_on_a - ub),
        "inputs": {"start": str(start), "run": str(run)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("start", type=Path)
    parser.add_argument("run", type=Path)
    parser.add_argument("--rows", type=int, default=512)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if not (args.run / "resume" / "online.npz").is_file():
        parser.error(f"{args.run} holds no resume/online.npz: pass an rl train-refiner output folder")
    result = drift(args.start, args.run, args.rows)
    print(json.dumps(result, indent=1))
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
