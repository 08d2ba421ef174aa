"""Can the perception tell that it cannot see the target? The spread of its keypoint's attention map,
clean and with the target hidden, next to how wrong the estimate is then.

    python experiments/hidden_target.py WORK/planner_full [--episodes 2] [--out FILE.json]

The planner alone runs at delay 0 (K = 5) on clean images, on the first seeds of every task of eval
--seed 700000 (seeds for choosing, apart from the DynBench table's).
At every chunk the same observation is also read as each condition leaves it (every condition with its
own live flow over its own frames, as eval would make it): the target's keypoint in each camera (the
slot `keypoint_labels` trains to sit on it) gives its attention map's spread (the standard deviation of
the softmax's position, in image pixels: `PlannerPolicy.read_objects_batch`, what eval
--hold-hidden-target reads), and the estimate's target error (cm) is scored against the simulator. A
carried estimate needs a signal that a frame does not show the target: the separation (AUROC) of the
spread between clean frames where a camera sees the target and the same frames with all of it hidden
says whether that signal is in the perception already, without training anything new.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import dsdyn
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS
from dsdyn.flow.perturb import parse_perturbation
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.inputs import observed_objects
from dsdyn.models.locate import SLOTS
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.agent import HiddenTargetHold, PlannerAgent
from dsdyn.runtime.closed_loop import planner_alone
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.runtime.methods import METHODS

EVAL_SEED = 1_000_000  # eval's: episode i of --seed S is seed EVAL_SEED + S + i
CONDITIONS = ("clean", "target-occlusion=0.5", "target-occlusion=1.0", "occlusion=0.5")


def auroc(low: list[float], high: list[float]) -> float | None:
    """P(a value from `high` exceeds one from `low`), ties half: how well a threshold separates them."""
    if not low or not high:
        return None
    a, b = np.asarray(low)[:, None], np.asarray(high)[None, :]
    return float((b > a).mean() + 0.5 * (b == a).mean())


def quantiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {f"p{q}": float(np.percentile(values, q)) for q in (5, 10, 50, 90, 95)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("planner", type=Path)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--seed", type=int, default=700_000, help="eval's --seed: a range kept for choosing")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "hidden_target.json")
    args = parser.parse_args()
    model, normalizer = load_planner(args.planner)
    if not model.cfg.estimates_objects:
        raise SystemExit(f"{args.planner}: not an estimate-head planner (train one with --head estimate)")
    cfg = model.cfg
    policy = PlannerPolicy(model, normalizer)
    agent = PlannerAgent(METHODS[planner_alone(cfg.variant)], policy, 0, 5)
    # rows: one per chunk, condition and camera
    rows: list[dict] = []
    for task in args.tasks.split(","):
        spec = TASKS[task]
        body = spec.tracked.index(spec.moving)
        slot = SLOTS[task][body]
        k = PROPRIO_DIM + 10 * body
        env = DynBenchEnv(task, image_size=cfg.image_size, cameras=cfg.cameras, target_masks=True)
        for i in range(args.episodes):
            seed = EVAL_SEED + args.seed + i
            obs, _ = env.reset(seed=seed)
            agent.reset(seed)
            perturbs = {c: None if c == "clean" else parse_perturbation(c, seed) for c in CONDITIONS}
            inputs = {c: PlannerInputs(cfg) for c in CONDITIONS}
            holds = {
                c: HiddenTargetHold(cfg.cameras) for c in CONDITIONS
            }  # what --hold-hidden-target acts on
            while True:
                t = env.steps
                seen = {
                    c: inputs[c].observe(obs if p is None else p.observe(obs, cfg.cameras, t))
                    for c, p in perturbs.items()
                }
                if t % 5 == 0:
                    reading = policy.read_objects_batch(list(seen.values()))
                    est, spreads = reading["estimate"], reading["keypoint_spread"]
                    truth = observed_objects(obs)
                    for j, c in enumerate(CONDITIONS):
                        err = float(np.linalg.norm(est[j, k : k + 3] - truth[k : k + 3]) * 100)
                        carried = holds[c].readings_held
                        held = holds[c](dict(seen[c], estimate=est[j], keypoint_spread=spreads[j]), t)
                        err_held = float(np.linalg.norm(held[k : k + 3] - truth[k : k + 3]) * 100)
                        carried = holds[c].readings_held > carried
                        for cam_i, cam in enumerate(cfg.cameras):
                            pixels = int(obs["target_mask"][cam].sum())
                            shown = (
                                pixels
                                if c == "clean"
                                else int((seen[c][cam] == obs[cam]).all(-1)[obs["target_mask"][cam]].sum())
                            )
                            rows.append(
                                {
                                    "task": task,
                                    "seed": seed,
                                    "t": t,
                                    "condition": c,
                                    "camera": cam,
                                    "target_px": pixels,
                                    "shown_px": shown,
                                    "spread_px": float(spreads[j, cam_i, slot]),
                                    "err_cm": err,
                                    "err_held_cm": err_held,
                                    "carried": carried,
                                }
                            )
                action = agent.act(t, obs, env.gripper_cmd)
                obs, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
        env.close()
        print(f"{task}: {len([r for r in rows if r['task'] == task])} rows", flush=True)
    summary = summarise(rows, cfg.cameras)
    for cam, s in summary["per_camera"].items():
        print(cam, {c: (round(v["spread_px_median"], 2), round(v["err_cm_mean"], 2)) for c, v in s.items()})
    print(
        "AUROC of the spread, seen against all hidden:",
        {c: v["spread"] for c, v in summary["auroc_hidden"].items()},
    )
    for c, v in summary["per_condition"].items():
        print(c, {key: round(x, 2) if isinstance(x, float) else x for key, x in v.items()})
    write_json_atomic(
        args.out,
        {
            "dsdyn": dsdyn.__version__,
            "planner": str(args.planner),
            "episodes": args.episodes,
            "seed": args.seed,
            **summary,
        },
    )
    print(f"saved {args.out}")


def summarise(rows: list[dict], cameras: tuple[str, ...]) -> dict:
    per_camera: dict[str, dict] = {}
    auroc_hidden = {}
    for cam in cameras:
        mine = [r for r in rows if r["camera"] == cam]
        per_camera[cam] = {}
        for c in CONDITIONS:
            cell = [r for r in mine if r["condition"] == c and r["target_px"] > 0]
            visible = [r for r in cell if r["shown_px"] > 0]
            hidden = [r for r in cell if r["shown_px"] == 0]
            per_camera[cam][c] = {
                "chunks_target_in_view": len(cell),
                "spread_px_median": float(np.median([r["spread_px"] for r in cell])) if cell else None,
                "spread_px_median_shown": float(np.median([r["spread_px"] for r in visible]))
                if visible
                else None,
                "spread_px_median_hidden": float(np.median([r["spread_px"] for r in hidden]))
                if hidden
                else None,
                "err_cm_mean": float(np.mean([r["err_cm"] for r in cell])) if cell else None,
            }
        clean = {
            (r["task"], r["seed"], r["t"]): r for r in mine if r["condition"] == "clean" and r["target_px"]
        }
        gone = [
            r
            for r in mine
            if r["condition"] == "target-occlusion=1.0" and (r["task"], r["seed"], r["t"]) in clean
        ]
        seen_spread = [r["spread_px"] for r in clean.values()]
        gone_spread = [r["spread_px"] for r in gone]
        auroc_hidden[cam] = {
            "spread": auroc(seen_spread, gone_spread),
            "spread_px_seen_quantiles": quantiles(seen_spread),
            "spread_px_hidden_quantiles": quantiles(gone_spread),
            "share_over_px": {
                str(t): {
                    "seen": float(np.mean(np.asarray(seen_spread) > t)),
                    "hidden": float(np.mean(np.asarray(gone_spread) > t)),
                }
                for t in (8, 12, 16)
            },
            "per_task": {
                task: auroc(
                    [r["spread_px"] for r in clean.values() if r["task"] == task],
                    [r["spread_px"] for r in gone if r["task"] == task],
                )
                for task in dict.fromkeys(r["task"] for r in mine)
            },
        }
    per_condition = {}  # every chunk once (the first camera's rows)
    for c in CONDITIONS:
        chunks = [r for r in rows if r["condition"] == c and r["camera"] == cameras[0]]
        carried = [r for r in chunks if r["carried"]]
        per_condition[c] = {
            "chunks": len(chunks),
            "err_cm_mean": float(np.mean([r["err_cm"] for r in chunks])),
            "err_held_cm_mean": float(np.mean([r["err_held_cm"] for r in chunks])),
            "carried_share": len(carried) / max(1, len(chunks)),
            "carried_err_cm_mean": float(np.mean([r["err_cm"] for r in carried])) if carried else None,
            "carried_err_held_cm_mean": float(np.mean([r["err_held_cm"] for r in carried]))
            if carried
            else None,
        }
    return {
        "conditions": list(CONDITIONS),
        "per_condition": per_condition,
        "per_camera": per_camera,
        "auroc_hidden": auroc_hidden,
    }


if __name__ == "__main__":
    main()
