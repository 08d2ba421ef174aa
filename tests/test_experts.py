"""Each scripted expert succeeds on a few seeds (the 100-seed table is benchmarks/expert_success.py)."""

import os

import numpy as np
import pytest

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS


def run_expert(env, seed):
    env.reset(seed=seed)
    expert = env.expert()
    actions = []
    while True:
        action = env.expert_action(expert)
        actions.append(action)
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return terminated, np.array(actions), info


@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_succeeds_on_three_seeds(name):
    env = DynBenchEnv(name, cameras=())
    for seed in (1000, 1001, 1002):
        ok, actions, info = run_expert(env, seed)
        assert ok, f"{name} seed {seed}: expert failed ({info})"
        assert np.all(actions >= S.ACTION_LOW - 1e-6) and np.all(actions <= S.ACTION_HIGH + 1e-6)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_task_potential_climbs_to_its_last_stage_along_an_expert_episode(name):
    """The refiner's reward shaping reads Task.potential: along a successful episode it ends at the
    last stage (2 or more), above where it started, and never falls by a stage on the way."""
    env = DynBenchEnv(name, cameras=())
    for seed in (1000, 1001):
        _, info = env.reset(seed=seed)
        expert, potentials = env.expert(), [env.task.potential(info)]
        while True:
            _, _, terminated, truncated, info = env.step(env.expert_action(expert))
            potentials.append(env.task.potential(info))
            if terminated or truncated:
                break
        assert terminated, f"{name} seed {seed}: expert failed"
        assert potentials[-1] >= 2.0 and potentials[-1] > potentials[0] + 0.9, (name, potentials[::10])
        assert np.diff(potentials).min() > -0.5, f"{name} seed {seed}: potential fell by a stage"


@pytest.mark.parametrize("name", ["conveyor_pick", "rolling_can"])
def test_expert_motion_is_smooth(name):
    """No teleporting: consecutive joint-target deltas change by a bounded amount."""
    env = DynBenchEnv(name, cameras=())
    _, actions, _ = run_expert(env, 7)
    jerk = np.abs(np.diff(actions[:, :7], axis=0))
    assert jerk.max() < 0.8 * 2 * S.JOINT_DELTA_MAX.max()


@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_succeeds_on_twenty_seeds(name):
    env = DynBenchEnv(name, cameras=())
    wins = sum(run_expert(env, 2000 + i)[0] for i in range(20))
    assert wins >= 19


PICK_TASKS = ["conveyor_pick", "dynamic_stack", "conveyor_sort", "rolling_ball", "rolling_can", "green_ball"]


@pytest.mark.parametrize("name", PICK_TASKS)
def test_pick_expert_never_opens_for_a_single_step(name):
    """Once the fingers close on an object they stay closed into the lift: the step that switches
    from closing to lifting used to command *open* for one step, in every pick demonstration."""
    env = DynBenchEnv(name, cameras=())
    _, actions, _ = run_expert(env, 11)
    gripper = actions[:, 7]
    closed = np.flatnonzero(gripper < 0.5)
    assert len(closed), f"{name}: the expert never closed the gripper"
    after = gripper[closed[0] :]
    runs, length = [], 0
    for g in after:
        if g >= 0.5:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    assert all(r > 1 for r in runs), f"{name}: open for one step between closes ({runs})"


def test_experts_lead_moving_targets_by_their_robots_tracking_lag(monkeypatch):
    """The lead is the robot's (`RobotModel.tracking_lag`, tuned per arm), not one constant: a far
    larger lag on the built-in Panda changes the expert's actions toward a moving cube and, leading
    the cube by half a second, costs it the grasp."""
    import dataclasses

    from dsdyn.dynbench import robot

    env = DynBenchEnv("conveyor_pick", cameras=())
    ok, tuned, _ = run_expert(env, 1000)
    assert ok and env.expert().lag == robot.ROBOTS["panda"].tracking_lag
    monkeypatch.setitem(robot.ROBOTS, "panda", dataclasses.replace(robot.ROBOTS["panda"], tracking_lag=0.5))
    env = DynBenchEnv("conveyor_pick", cameras=())
    ok, leading, _ = run_expert(env, 1000)
    assert env.expert().lag == 0.5
    n = min(len(tuned), len(leading))
    assert not np.allclose(tuned[:n], leading[:n]) and not ok


@pytest.mark.parametrize("name", ["conveyor_pick", "rolling_ball"])
def test_pick_expert_tries_again_after_a_missed_grasp(name):
    """Keep the fingers open through the expert's first close and lift: the object stays behind, so
    within `regrasp_steps` of lifting the expert goes back to approach, and the second grasp succeeds
    (what makes it a teacher for a policy's own states, where grasps miss)."""
    env = DynBenchEnv(name, cameras=())
    env.reset(seed=1003)
    expert = env.expert()
    phases = []
    while True:
        action = env.expert_action(expert)
        phases.append(expert.phase)
        first_try = "close" in phases and "approach" not in phases[phases.index("close") :]
        if first_try:
            action[7] = 1.0  # the fingers stay open: the grasp misses
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    lifted = phases.index("lift")
    assert "approach" in phases[lifted : lifted + expert.regrasp_steps + 2], phases[lifted : lifted + 10]
    assert terminated, f"{name}: no success after the regrasp ({phases[-1]} at step {env.steps})"


def test_insert_expert_steers_the_pegs_tip_not_its_centre():
    """The peg tilts a few degrees in the fingers; what must meet the hole is its tip, half the peg's
    length down its axis from the centre, on the side the tilt swings it to."""
    from dsdyn.dynbench.tasks.moving_insert import PEG_HALF

    env = DynBenchEnv("moving_insert", cameras=())
    env.reset(seed=1000)
    expert = env.expert()
    centre = env.sim.body_pos("peg")
    axis = env.sim.data.xmat[env.sim.body_id("peg")].reshape(3, 3)[:, 2]
    tip = expert.steered()
    assert np.linalg.norm(tip - centre) == pytest.approx(PEG_HALF, abs=1e-9)
    assert tip[2] < centre[2] - 0.95 * PEG_HALF
    assert np.allclose(tip[:2] - centre[:2], -np.sign(axis[2]) * axis[:2] * PEG_HALF)


@pytest.mark.skipif(not os.environ.get("MENAGERIE_ROOT"), reason="needs MENAGERIE_ROOT (franka_emika_panda/)")
@pytest.mark.parametrize("name", ["conveyor_sort", "moving_insert"])
def test_experts_succeed_on_the_menagerie_panda(name):
    """The two tasks that failed on the Menagerie arm (conveyor_sort: its longer fingers struck the
    second cube from a 4 cm hover; moving_insert: its peg tilts 3-4 degrees and the tip missed)."""
    env = DynBenchEnv(name, cameras=(), robot="menagerie")
    wins = sum(run_expert(env, 2000 + i)[0] for i in range(20))
    assert wins >= 19
