"""Can a refiner predict DAgger's labels from what it sees? The expert's residual labels of DAgger runs'
online buffers (`train-refiner --mode sft --expert-labels`), fitted by a fresh refiner of the same
shape on the rows of some runs (at several sizes) and scored on the rows of another run (other
training seeds: other episodes), beside predicting zero (the planner alone) and per dimension.

A held-out error at or above zero's means the labels are not a function of the refiner's inputs that
this much data teaches: a refiner fitted to them adds noise to the planner. An error that falls with
the rows means the fit is limited by data.

    python experiments/refiner_label_fit.py data/ls2/refiner_dagger-s0 data/ls2/refiner_dagger-s1 \
        --held-out data/ls2/refiner_dagger-s2 --out experiments/results/refiner_label_fit/dagger.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_refiner
from dsdyn.models.refiner import Refiner


def labelled_rows(run: Path) -> list[torch.Tensor]:
    """(state, planned, label) of a run's labelled online rows, from its resume state."""
    d = np.load(run / "resume" / "online.npz")
    keep = d["valid"].astype(bool) & ~np.isnan(d["label"]).any(1)
    return [torch.as_tensor(d[k][keep]) for k in ("state", "planned", "label")]


def predict(model: Refiner, state: torch.Tensor, planned: torch.Tensor) -> torch.Tensor:
    size = model.cfg.image_size
    no_images = torch.zeros((len(state), 0, size, size, 3), dtype=torch.uint8)
    return model.actor.mode(model.encoder(no_images, state), planned)


def fit(model: Refiner, rows: list[torch.Tensor], steps: int, batch: int, lr: float, seed: int) -> float:
    params = list(model.encoder.parameters()) + list(model.actor.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        pick = torch.randint(0, len(rows[0]), (batch,), generator=g)
        state, planned, label = (x[pick] for x in rows)
        loss = F.mse_loss(predict(model, state, planned), label)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return float(loss.detach())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="DAgger runs whose rows are fitted")
    p.add_argument("--held-out", type=Path, required=True, help="a DAgger run whose rows are scored")
    p.add_argument("--sizes", default="5000,10000,20000,40000", help="rows fitted (the runs' first)")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("experiments/results/refiner_label_fit/fit.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    shape = load_refiner(args.held_out / "model")[0].cfg
    train = [torch.cat(x) for x in zip(*(labelled_rows(r) for r in args.runs))]
    state, planned, label = labelled_rows(args.held_out)
    zero = label.pow(2).mean(0)
    print(f"held out {len(label)} rows; predicting zero: {float(zero.mean()):.3f}", zero.numpy().round(2))
    result = {
        "runs": [str(r) for r in args.runs],
        "held_out": str(args.held_out),
        "rows_available": len(train[0]),
        "zero_mse": float(zero.mean()),
        "zero_mse_per_dim": zero.tolist(),
        "fits": [],
    }
    for size in (int(s) for s in args.sizes.split(",")):
        n = min(size, len(train[0]))
        torch.manual_seed(args.seed)
        model = Refiner(shape)
        loss = fit(model, [x[:n] for x in train], args.steps, args.batch, args.lr, args.seed)
        with torch.no_grad():
            per = (predict(model, state, planned) - label).pow(2).mean(0)
        result["fits"].append(
            {"rows": n, "train_mse": loss, "held_out_mse": float(per.mean()), "per_dim": per.tolist()}
        )
        print(f"{n} rows: train {loss:.3f}, held out {float(per.mean()):.3f}", per.numpy().round(2))
    write_json_atomic(args.out, result)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
