"""Linear probe: how well the target's position relative to the TCP can be read from what the
planner sees (its image tokens; for the estimate head its image features and the estimate of the
objects it plans from), per task, in cm, on held-out episodes.

    python experiments/planner_probe.py WORK/planner_full [--episodes 40] [--out FILE.json]

The planner run's own data (its flow datasets, through the cache it trained from) and validation
split are used: a ridge regression per task is fitted on frames of training episodes (its penalty
chosen on a fifth of them) and scored on the planner's held-out episodes. Next to it, the error of
predicting the training mean (what a probe of features that say nothing would reach).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.episodes import read_episode
from dsdyn.io.planner_data import PlannerData, planner_training_data, target_state
from dsdyn.models.inputs import rgb_input
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.stages.planner_batches import motion_rows

PENALTIES = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def target_offsets(path: str, task: str) -> np.ndarray:
    """(T, 3) position of the task's moving body minus the TCP's, from the recorded state (m)."""
    ep = read_episode(Path(path), images=False)
    return target_state(ep.privileged, ep.state["ee_pos"], task)[:, :3]


@torch.no_grad()
def features(model, data: PlannerData, rows: np.ndarray, normalizer=None) -> np.ndarray:
    """The planner's image tokens of each frame, flattened: (N, tokens * dim); for a planner that
    estimates the objects (`normalizer` given), its image features and the object state it plans from
    (the measured robot state, which holds the TCP the target is measured from, and the estimate)."""
    out = []
    for i in range(0, len(rows), 256):
        order = np.argsort(rows[i : i + 256])  # sorted reads from the memory map, rows kept in order
        r = rows[i : i + 256][order]
        rgb = rgb_input(torch.from_numpy(np.array(data.rgb[r])))
        x = model.encode_images(rgb, motion_rows(data, model.cfg, r, "cpu")).flatten(1)
        if normalizer is not None:
            proprio = normalizer.objects(torch.from_numpy(np.array(data.objects[r])))[:, :PROPRIO_DIM]
            x = torch.cat([x, model.estimate(x, proprio)], dim=1)
        out.append(x.numpy()[np.argsort(order)])
    return np.concatenate(out)


def ridge(x: np.ndarray, y: np.ndarray, penalty: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mean, scale = x.mean(0), x.std(0) + 1e-6
    z = (x - mean) / scale
    w = np.linalg.solve(z.T @ z + penalty * len(z) * np.eye(z.shape[1]), z.T @ (y - y.mean(0)))
    return w, mean, scale


def predict(x, fit, y_mean):
    w, mean, scale = fit
    return ((x - mean) / scale) @ w + y_mean


def error_cm(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred - truth, axis=1).mean() * 100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("planner", type=Path)
    parser.add_argument("--episodes", type=int, default=40, help="training episodes per task for the probe")
    parser.add_argument("--stride", type=int, default=2, help="use every n-th frame")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "planner_probe.json")
    args = parser.parse_args()
    torch.manual_seed(0)
    model, normalizer = load_planner(args.planner)
    model.eval()
    estimates = model.cfg.estimates_objects
    data, run = planner_training_data(args.planner, model.cfg, objects=estimates)
    train_eps, val_eps = data.split(run["val_fraction"], run["seed"])
    rng = np.random.default_rng(0)
    per_task = {}

    def frames(ids, task):
        rows = np.concatenate([data.frames_of(np.array([i]))[:: args.stride] for i in ids])
        y = np.concatenate([target_offsets(data.episodes[i]["file"], task)[:: args.stride] for i in ids])
        return features(model, data, rows, normalizer if estimates else None), y

    for task in data.tasks:
        fit_eps = rng.permutation([i for i in train_eps if data.episodes[i]["task"] == task])[: args.episodes]
        test_eps = [i for i in val_eps if data.episodes[i]["task"] == task]
        if len(fit_eps) < 5 or not test_eps:
            continue

        cut = max(1, len(fit_eps) // 5)
        x_sel, y_sel = frames(fit_eps[:cut], task)
        x_fit, y_fit = frames(fit_eps[cut:], task)
        scores = {
            p: error_cm(predict(x_sel, ridge(x_fit, y_fit, p), y_fit.mean(0)), y_sel) for p in PENALTIES
        }
        best = min(scores, key=scores.get)
        x_all, y_all = np.concatenate([x_sel, x_fit]), np.concatenate([y_sel, y_fit])
        x_test, y_test = frames(test_eps, task)
        probe = error_cm(predict(x_test, ridge(x_all, y_all, best), y_all.mean(0)), y_test)
        per_task[task] = {
            "probe_cm": probe,
            "mean_predictor_cm": error_cm(np.broadcast_to(y_all.mean(0), y_test.shape), y_test),
            "penalty": best,
            "fit_frames": len(x_all),
            "test_frames": len(x_test),
        }
        mean = per_task[task]["mean_predictor_cm"]
        print(f"{task:15s} probe {probe:5.2f} cm   mean predictor {mean:5.2f} cm")
    result = {
        "dsdyn": dsdyn.__version__,
        "planner": str(args.planner),
        "encoder": model.cfg.encoder,
        "variant": model.cfg.variant,
        "features": (
            "image features, measured robot state and estimate" if estimates else "image tokens, flattened"
        ),
        "mean_probe_cm": float(np.mean([r["probe_cm"] for r in per_task.values()])),
        "per_task": per_task,
    }
    write_json_atomic(args.out, result)
    print(f"mean {result['mean_probe_cm']:.2f} cm; saved {args.out}")


if __name__ == "__main__":
    main()
