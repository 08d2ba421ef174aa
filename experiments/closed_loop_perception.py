"""How wrong an estimate-head planner's perception is on its own closed-loop states, and where the
gripper closes: the look at the rollouts that held-out demonstration frames cannot give.

    python experiments/closed_loop_perception.py WORK/planner_full [--episodes 6] [--perturb SPEC]
        [--out FILE.json]

The planner runs alone at delay 0 (K = 5) on the first evaluation seeds of every task. At each chunk
its estimate of the moving target (position relative to the TCP, velocity) is compared with the
simulator's truth, and at the first step the gripper is commanded shut, the true distance from the
TCP to the target is kept (errors are also given for the chunks where the target was within 15 and
5 cm of the TCP: a failed episode's target rides out of view, where no estimate can be right). Next
to them, per task, success and first stage. Compare with experiments/perception_errors.py, the same
error on held-out demonstration frames. With --perturb (eval's perturbations, for example
target-occlusion=0.5), the planner sees perturbed images and its estimate is scored against the same
truth: how much of a condition's cost is the perception's.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.spec import GRIPPER_OPEN_AT
from dsdyn.dynbench.tasks import TASKS
from dsdyn.flow.perturb import parse_perturbation
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.inputs import observed_objects
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.agent import PlannerAgent
from dsdyn.runtime.closed_loop import _agent_act, planner_alone, play_episode
from dsdyn.runtime.methods import METHODS

EVAL_SEED = 1_000_000


class Score:
    """Per step of a task's episodes: the error of a chunk's estimate of the moving target (its
    features start at `k`) and the distance to it where the gripper is first commanded shut."""

    def __init__(self, k: int, estimates: list[np.ndarray]):
        self.k, self.estimates = k, estimates
        self.pos: list[float] = []
        self.vel: list[float] = []
        self.near: list[float] = []
        self.mid: list[float] = []
        self.first: list[float] = []
        self.close_at: list[float] = []
        self.closed = False
        self.episodes = 0

    def begin(self) -> None:
        self.closed = False
        self.episodes += 1

    def on_step(self, obs: dict, action: np.ndarray) -> None:
        k, truth = self.k, observed_objects(obs)
        if self.estimates:  # this step's act made a chunk: score its estimate
            est = self.estimates.pop()
            self.estimates.clear()
            err = float(np.linalg.norm(est[k : k + 3] - truth[k : k + 3]) * 100)
            if len(self.first) < self.episodes:  # the episode's first chunk
                self.first.append(err)
            self.pos.append(err)
            self.vel.append(float(np.linalg.norm(est[k + 7 : k + 10] - truth[k + 7 : k + 10]) * 100))
            distance = np.linalg.norm(truth[k : k + 3])
            if distance < 0.05:
                self.near.append(err)
            if distance < 0.15:
                self.mid.append(err)
        opening = obs["gripper_cmd"][0] >= GRIPPER_OPEN_AT
        if not self.closed and opening and action[7] < GRIPPER_OPEN_AT:
            self.closed = True
            self.close_at.append(float(np.linalg.norm(truth[k : k + 3]) * 100))

    def summary(self) -> dict:
        return {
            "target_pos_err_cm": float(np.mean(self.pos)),
            "target_pos_err_first_chunk_cm": float(np.mean(self.first)),
            "target_pos_err_within_5cm_cm": float(np.mean(self.near)) if self.near else None,
            "target_pos_err_within_15cm_cm": float(np.mean(self.mid)) if self.mid else None,
            "target_vel_err_cm_s": float(np.mean(self.vel)),
            "gripper_closes_cm_from_target_median": (
                float(np.median(self.close_at)) if self.close_at else None
            ),
            "episodes_that_close": len(self.close_at),
        }


def _perturbed_act(agent: PlannerAgent, env: DynBenchEnv, perturb, obs: dict) -> np.ndarray:
    """The agent's action on `obs` as `perturb` (or nothing, for None) leaves its camera images."""
    return _agent_act(agent, env, obs if perturb is None else perturb.observe(obs, env.cameras, env.steps))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("planner", type=Path)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--perturb", default=None, help="an eval --perturb spec, e.g. target-occlusion=0.5")
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "closed_loop_perception.json"
    )
    args = parser.parse_args()
    model, normalizer = load_planner(args.planner)
    if not model.cfg.estimates_objects:
        raise SystemExit(f"{args.planner}: not an estimate-head planner (train one with --head estimate)")
    policy = PlannerPolicy(model, normalizer)
    std, mean = (torch.from_numpy(a) for a in (normalizer.objects_std, normalizer.objects_mean))
    estimates: list[np.ndarray] = []
    estimate = model.estimate

    def recording(features, proprio):  # every chunk's estimate, in raw units
        est = estimate(features, proprio)
        estimates.append((est * std + mean)[0].numpy())
        return est

    model.estimate = recording
    agent = PlannerAgent(METHODS[planner_alone(model.cfg.variant)], policy, 0, 5)
    per_task = {}
    for task in args.tasks.split(","):
        spec = TASKS[task]
        score = Score(PROPRIO_DIM + 10 * spec.tracked.index(spec.moving), estimates)
        perturb = parse_perturbation(args.perturb) if args.perturb else None
        masks = perturb is not None and perturb.needs_target_mask
        env = DynBenchEnv(
            task, image_size=model.cfg.image_size, cameras=model.cfg.cameras, target_masks=masks
        )
        wins = reached = 0
        for i in range(args.episodes):
            obs, info = env.reset(seed=EVAL_SEED + i)
            agent.reset(EVAL_SEED + i)
            score.begin()
            seen = None if perturb is None else replace(perturb, seed=EVAL_SEED + i)
            act = partial(_perturbed_act, agent, env, seen)
            ok, got = play_episode(env, obs, info, act, score.on_step)
            wins, reached = wins + ok, reached + got
        env.close()
        per_task[task] = {
            "episodes": args.episodes,
            "success": wins / args.episodes,
            "first_stage": reached / args.episodes,
            **score.summary(),
        }
        r = per_task[task]
        print(
            f"{task:15s} success {r['success']:.2f} first {r['first_stage']:.2f} | target error "
            f"{r['target_pos_err_cm']:5.2f} cm (first chunk {r['target_pos_err_first_chunk_cm']:5.2f}, "
            f"within 15 cm: {r['target_pos_err_within_15cm_cm']}, "
            f"5 cm: {r['target_pos_err_within_5cm_cm']}) "
            f"vel {r['target_vel_err_cm_s']:5.1f} cm/s | closes {r['gripper_closes_cm_from_target_median']} "
            f"cm from it ({r['episodes_that_close']} episodes)",
            flush=True,
        )
    mean = float(np.mean([r["target_pos_err_cm"] for r in per_task.values()]))
    run = {
        "dsdyn": dsdyn.__version__,
        "planner": str(args.planner),
        "delay": 0,
        "execute": 5,
        "perturb": args.perturb,
    }
    result = {**run, "mean_target_pos_err_cm": mean, "per_task": per_task}
    write_json_atomic(args.out, result)
    print(f"mean closed-loop target error {result['mean_target_pos_err_cm']:.2f} cm; saved {args.out}")


if __name__ == "__main__":
    main()
