"""Where an estimate-head planner's perception is wrong, and what a filter over time would recover.

    python experiments/perception_errors.py WORK/planner_full [--every 5] [--out FILE.json]

On the planner's held-out episodes (its own cache and split), every frame's estimate of the moving
target is compared with the recorded truth: its position relative to the TCP (cm) and its velocity
(cm/s), per task, by the distance from the TCP to the target (what matters is the error near the
grasp), and split into a per-episode bias (the episode's mean error) and what varies from frame to
frame (which averaging over frames could remove). Then the estimates are read every `--every`
frames, as a closed loop of that execution horizon reads them, and passed through an alpha-beta
filter in the world frame (the TCP is measured exactly, so world = relative + TCP): its error says
how much a filter at inference would gain before anyone builds one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.dynbench.spec import CONTROL_DT
from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.planner_data import PlannerData, planner_training_data
from dsdyn.models.inputs import rgb_input
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.stages.planner_batches import motion_rows

DISTANCES = ((0.0, 0.05), (0.05, 0.15), (0.15, 10.0))
ALPHAS = (0.3, 0.5, 0.7)


@torch.no_grad()
def estimates(model, normalizer, data: PlannerData, rows: np.ndarray) -> np.ndarray:
    """The object features (raw units, robot part as measured) the perception estimates at `rows`."""
    out = []
    for i in range(0, len(rows), 256):
        r = rows[i : i + 256]
        true = torch.from_numpy(np.array(data.objects[r]))
        proprio = normalizer.objects(true)[:, :PROPRIO_DIM]
        rgb = rgb_input(torch.from_numpy(np.array(data.rgb[r])))
        features = model.encode_images(rgb, motion_rows(data, model.cfg, r, "cpu"))
        est = model.estimate(features, proprio)
        out.append(
            (
                est * torch.from_numpy(normalizer.objects_std) + torch.from_numpy(normalizer.objects_mean)
            ).numpy()
        )
    return np.concatenate(out)


def alpha_beta(z: np.ndarray, dt: float, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Filtered positions and velocities of (T, 3) measurements `z` taken `dt` apart (beta from
    alpha, the critically damped choice)."""
    beta = alpha**2 / (2 - alpha)
    x, v = z[0].copy(), np.zeros(3)
    xs, vs = [x.copy()], [v.copy()]
    for m in z[1:]:
        x = x + v * dt
        r = m - x
        x = x + alpha * r
        v = v + beta / dt * r
        xs.append(x.copy())
        vs.append(v.copy())
    return np.array(xs), np.array(vs)


def summary(errors: list[np.ndarray]) -> float:
    return float(np.linalg.norm(np.concatenate(errors), axis=1).mean() * 100) if errors else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("planner", type=Path)
    parser.add_argument(
        "--every", type=int, default=5, help="frames between two reads (the execution horizon)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "perception_errors.json"
    )
    args = parser.parse_args()
    model, normalizer = load_planner(args.planner)
    model.eval()
    if not model.cfg.estimates_objects:
        raise SystemExit(f"{args.planner}: not an estimate-head planner (train one with --head estimate)")
    data, run = planner_training_data(args.planner, model.cfg, objects=True)
    _, val_eps = data.split(run["val_fraction"], run["seed"])
    dt = args.every * CONTROL_DT
    per_task: dict[str, dict] = {}
    for task in data.tasks:
        spec = TASKS[task]
        k = PROPRIO_DIM + 10 * spec.tracked.index(spec.moving)
        acc: dict[str, list] = {
            "pos": [],
            "first": [],
            "vel": [],
            "bias": [],
            "vary": [],
            "sub": [],
            "sub_near": [],
            "sub_vel": [],
            "prior_vel": [],
        }
        # The prior's velocity error: the task's mean target velocity over all its recorded frames, for
        # every frame (what knowing the task and nothing of the motion gives).
        own = np.array([i for i, e in enumerate(data.episodes) if e["task"] == task])
        prior = np.array(data.objects[data.frames_of(own)])[:, k + 7 : k + 10].mean(0)
        acc |= {f"near_{lo}": [] for lo, _ in DISTANCES}
        for a in ALPHAS:
            acc |= {f"ab{a}": [], f"ab{a}_near": [], f"ab{a}_vel": [], f"rel_ab{a}": []}
        for e in (i for i in val_eps if data.episodes[i]["task"] == task):
            rows = data.frames_of(np.array([e]))
            true = np.array(data.objects[rows])
            est = estimates(model, normalizer, data, rows)
            err = est[:, k : k + 3] - true[:, k : k + 3]
            verr = est[:, k + 7 : k + 10] - true[:, k + 7 : k + 10]
            acc["pos"].append(err)
            acc["first"].append(err[:1])  # the episode's first frame (compare closed_loop_perception.py)
            acc["vel"].append(verr)
            acc["prior_vel"].append(true[:, k + 7 : k + 10] - prior)
            acc["bias"].append(np.broadcast_to(err.mean(0), err.shape))
            acc["vary"].append(err - err.mean(0))
            dist = np.linalg.norm(true[:, k : k + 3], axis=1)
            for lo, hi in DISTANCES:
                acc[f"near_{lo}"].append(err[(dist >= lo) & (dist < hi)])
            tcp = true[:, 8:11]  # measured exactly: the estimate's robot part is the truth
            reads = np.arange(0, len(rows), args.every)
            acc["sub"].append(err[reads])
            acc["sub_near"].append(err[reads][dist[reads] < DISTANCES[0][1]])
            acc["sub_vel"].append(verr[reads])
            world = est[reads, k : k + 3] + tcp[reads]
            near = dist[reads] < DISTANCES[0][1]
            for a in ALPHAS:
                x, v = alpha_beta(world, dt, a)
                acc[f"ab{a}"].append(x - tcp[reads] - true[reads, k : k + 3])
                acc[f"ab{a}_near"].append(acc[f"ab{a}"][-1][near])
                acc[f"ab{a}_vel"].append(v - true[reads, k + 7 : k + 10])
                x, _ = alpha_beta(est[reads, k : k + 3], dt, a)  # relative to the TCP instead
                acc[f"rel_ab{a}"].append(x - true[reads, k : k + 3])
        per_task[task] = {name: summary(errs) for name, errs in acc.items()}
        r = per_task[task]
        print(
            f"{task:15s} pos {r['pos']:5.2f} cm (bias {r['bias']:5.2f}, varying {r['vary']:5.2f}; "
            f"<5 cm {r['near_0.0']:5.2f}) vel {r['vel']:5.1f} cm/s (prior {r['prior_vel']:5.1f}) | filter "
            + " ".join(
                f"{a}: {r[f'ab{a}']:5.2f} cm (<5 cm {r[f'ab{a}_near']:5.2f}) {r[f'ab{a}_vel']:5.1f} cm/s"
                for a in ALPHAS
            )
        )
    names = next(iter(per_task.values())).keys()
    result = {
        "dsdyn": dsdyn.__version__,
        "planner": str(args.planner),
        "every": args.every,
        "units": "position errors cm, velocity errors cm/s, mean over held-out frames",
        "mean": {n: float(np.nanmean([r[n] for r in per_task.values()])) for n in names},
        "per_task": per_task,
    }
    write_json_atomic(args.out, result)
    print("mean", json.dumps({n: round(v, 2) for n, v in result["mean"].items()}))
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
