"""The closed-loop check train-planner runs while it trains, and the episode loop eval shares."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.planner import PlannerConfig
from dsdyn.runtime.closed_loop import closed_loop, planner_alone, play_episode
from dsdyn.stages import train_planner


class HoldStill:
    """A planner stand-in whose every chunk holds the arm still with the gripper open."""

    def __init__(self):
        self.cfg = PlannerConfig(variant="base", horizon=4)
        self.calls = 0

    def reset(self, seed):
        """Nothing random to reseed."""

    def infer(self, obs, **_):
        self.calls += 1
        return {"actions": np.tile(np.r_[np.zeros(7), 1.0].astype(np.float32), (self.cfg.horizon, 1))}


def test_each_variant_runs_alone_as_eval_names_it():
    assert planner_alone("full") == "dsdyn-no-refiner"
    assert planner_alone("base") == "pi05"
    assert planner_alone("no-flow") == "vlash"
    with pytest.raises(ValueError, match="no method"):
        planner_alone("nonsense")


def test_a_policy_that_never_moves_never_succeeds_nor_reaches_the_first_stage():
    policy = HoldStill()
    result = closed_loop(policy, ("conveyor_pick",), episodes=1, seeds=1_000_000, execute=2)
    assert result["rollout_success"] == 0.0 and result["rollout_first_stage"] == 0.0
    assert policy.calls >= DynBenchEnv("conveyor_pick", cameras=()).task.time_limit // 2


def test_play_episode_reports_the_expert_reaching_its_first_stage_and_succeeding():
    env = DynBenchEnv("rolling_ball", cameras=())
    obs, info = env.reset(seed=5)
    expert = env.expert()
    seen = []
    ok, reached = play_episode(
        env, obs, info, lambda o: env.expert_action(expert), lambda o, a: seen.append(a)
    )
    assert ok and reached and len(seen) == env.steps


def test_training_logs_closed_loop_success_and_trivial_baselines(debug_planner_cfg, tmp_path):
    cfg = replace(
        debug_planner_cfg,
        out=tmp_path / "run",
        steps=4,
        eval_every=4,
        val_fraction=0.5,
        rollout_every=4,
        rollout_episodes=1,
    )
    out = train_planner.run(cfg)
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert set(last["rollout_per_task"]) == {"conveyor_pick", "dynamic_drop"}
    assert 0.0 <= last["rollout_success"] <= 1.0 and 0.0 <= last["rollout_first_stage"] <= 1.0
    # The trivial predictors are measured on the same held-out chunks; the expert moves, so
    # predicting no motion has a real error, and the previous action differs from it.
    assert last["val_joint_mae_zero_rad"] > 1e-3
    assert last["val_joint_mae_previous_rad"] != pytest.approx(last["val_joint_mae_zero_rad"])
    # The auxiliary head's target-position error on held-out frames, beside predicting the mean.
    assert last["val_target_pos_err_cm"] > 0 and last["val_target_pos_err_mean_cm"] > 1.0
    final = json.loads((out / "manifest.json").read_text())["final"]
    assert final["rollout_success"] == last["rollout_success"]


def test_the_closed_loop_checks_during_training_change_no_weight(debug_planner_cfg, tmp_path):
    """`--rollout-every 0` is only cheaper: every random draw of a step is seeded by the step, so the
    checks' episodes in between leave the weights as they would be without them."""
    cfg = replace(debug_planner_cfg, steps=6, eval_every=3, rollout_episodes=1)
    checked = train_planner.run(replace(cfg, out=tmp_path / "checked", rollout_every=3))
    plain = train_planner.run(replace(cfg, out=tmp_path / "plain", rollout_every=0))
    rows = [json.loads(line) for line in (checked / "metrics.jsonl").read_text().splitlines()]
    assert any("rollout_success" in r for r in rows)
    a, b = load_planner(checked / "model")[0].state_dict(), load_planner(plain / "model")[0].state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
