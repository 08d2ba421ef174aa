"""Every DynBench task, every time: builds, resets, steps, renders, is deterministic, passes check_env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dsdyn.dynbench  # noqa: F401  (registers the gym ids)
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv, NonFiniteAction
from dsdyn.dynbench.tasks import TASKS, make_task, resolve_tasks, task_class
from dsdyn.registry import UnknownName

ALL = resolve_tasks("all") + resolve_tasks("all-v0")
"""Every task of every DynBench version (v0 is built, stepped and checked by gymnasium; the rest of the
suite runs v1, what every command runs)."""
V1 = resolve_tasks("all")


def test_there_are_nine_tasks():
    assert len(TASKS) == 9
    assert len({cls.gym_id for cls in TASKS.values()}) == 9


def _rollout(env: DynBenchEnv, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    frames, states = [obs["front"]], [obs["qpos"]]
    for _ in range(steps):
        action = rng.uniform(S.ACTION_LOW, S.ACTION_HIGH).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        frames.append(obs["front"])
        states.append(np.concatenate([obs["qpos"], obs["privileged"]]))
    return obs, info, frames, states


@pytest.mark.parametrize("name", ALL)
def test_task_builds_steps_renders_without_nans(name):
    env = DynBenchEnv(name, image_size=48)
    obs, info, frames, _ = _rollout(env, seed=5, steps=12)
    for cam in ("front", "wrist"):
        assert obs[cam].shape == (48, 48, 3) and obs[cam].dtype == np.uint8
        assert obs[cam].std() > 5, f"{cam} image is flat: the camera sees nothing"
    for key in ("qpos", "qtarget", "gripper", "ee_pos", "ee_quat", "privileged"):
        assert np.all(np.isfinite(obs[key])), key
    assert obs["privileged"].shape == (10 * len(env.task.tracked),)
    assert obs["instruction"] in env.task.instructions
    assert all(isinstance(v, (bool, int, float)) for v in info.values())
    assert not np.array_equal(frames[0], frames[-1]), "nothing moved in 12 steps"
    _, start = env.reset(seed=5)
    assert start[env.task.milestone] == 0, "the first stage is done before the robot has moved"
    env.close()


@pytest.mark.parametrize("name", V1)
def test_task_is_deterministic_per_seed(name):
    env = DynBenchEnv(name, image_size=32)
    a = _rollout(env, seed=11, steps=8)
    b = _rollout(env, seed=11, steps=8)
    c = _rollout(env, seed=12, steps=8)
    assert all(np.array_equal(x, y) for x, y in zip(a[2], b[2]))
    assert all(np.array_equal(x, y) for x, y in zip(a[3], b[3]))
    assert not all(np.array_equal(x, y) for x, y in zip(a[3], c[3])), "different seeds gave the same episode"
    env.close()


@pytest.mark.parametrize("name", ALL)
def test_task_passes_gymnasium_check_env(name):
    env = gym.make(task_class(name).gym_id, image_size=32)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", V1)
def test_target_moves_fast_enough_for_optical_flow(name):
    """The moving target covers at least 3.5 cm (about 4 px of the front image) per second.

    NOTES: slow objects vanish from optical flow at low resolution."""
    env = DynBenchEnv(name, cameras=())
    env.reset(seed=0)
    target = env.task.moving
    start = env.sim.body_pos(target)
    for _ in range(S.CONTROL_HZ):
        env.step(np.zeros(S.ACTION_DIM, np.float32) + np.r_[np.zeros(7), env.gripper_cmd].astype(np.float32))
    moved = np.linalg.norm((env.sim.body_pos(target) - start)[:2])
    assert moved > 0.035, f"{name}: target moved only {moved:.3f} m in 1 s"


def test_nan_action_is_refused_with_the_step():
    env = DynBenchEnv("rolling_ball", cameras=())
    env.reset(seed=0)
    action = np.zeros(S.ACTION_DIM, np.float32)
    action[2] = np.nan
    with pytest.raises(NonFiniteAction, match="step 0"):
        env.step(action)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_actions_are_clipped_to_the_documented_bounds():
    env = DynBenchEnv("conveyor_pick", cameras=())
    env.reset(seed=0)
    before = env.qtarget.copy()
    env.step(np.full(S.ACTION_DIM, 10.0, np.float32))
    assert np.allclose(env.qtarget - before, S.JOINT_DELTA_MAX)
    assert env.gripper_cmd == 1.0


@pytest.mark.parametrize(
    ("command", "executed"), [(0.0, 0.0), (0.3, 0.0), (0.49, 0.0), (0.5, 1.0), (0.9, 1.0)]
)
def test_gripper_command_is_executed_binarised_and_observed_as_executed(command, executed):
    env = DynBenchEnv("conveyor_pick", cameras=())
    env.reset(seed=0)
    action = np.zeros(S.ACTION_DIM, np.float32)
    action[7] = command
    obs, *_ = env.step(action)
    assert env.gripper_cmd == executed and obs["gripper_cmd"][0] == executed
    assert env.sim.data.ctrl[env.sim.gripper_act] == pytest.approx(executed * env.robot.gripper_ctrl_scale)


def test_unknown_task_names_the_closest_one():
    with pytest.raises(UnknownName, match="Did you mean 'rolling_can'"):
        make_task("rolling_cam")
    with pytest.raises(UnknownName, match="Valid: conveyor_pick"):
        resolve_tasks("conveyor_pick,nope")
    assert resolve_tasks("all") == list(TASKS)


def test_a_shorter_time_limit_truncates_there_and_a_bad_one_is_refused():
    from dsdyn.errors import DsdynError

    env = DynBenchEnv("conveyor_pick", cameras=(), time_limit=3)
    env.reset(seed=0)
    ends = [env.step(np.zeros(8, np.float32))[3] for _ in range(3)]
    assert ends == [False, False, True] and env.time_limit == 3
    assert DynBenchEnv("conveyor_pick", cameras=()).time_limit == make_task("conveyor_pick").time_limit
    with pytest.raises(DsdynError, match="at least one step"):
        DynBenchEnv("conveyor_pick", cameras=(), time_limit=0)


def test_body_masks_are_the_bodies_own_pixels_as_the_camera_sees_them():
    """`body_masks` of the moving target is the observation's `target_mask` in every camera; the task's
    tracked bodies' masks do not overlap, the target's follows it as it moves, and asking for masks
    leaves the images the env renders as they were."""
    env = DynBenchEnv("moving_insert", image_size=64, target_masks=True)
    obs, _ = env.reset(seed=2)
    task = env.task
    for cam in env.cameras:
        masks = env.body_masks(cam, task.tracked)
        assert masks.shape == (len(task.tracked), 64, 64)
        assert np.array_equal(masks[task.tracked.index(task.moving)], obs["target_mask"][cam])
        assert masks.sum() == masks.any(0).sum() > 20
        assert np.array_equal(env.render_camera(cam), obs[cam])
    moved, *_ = env.step(np.zeros(8, np.float32))
    assert np.array_equal(env.body_masks("front", [task.moving])[0], moved["target_mask"]["front"])
    assert not np.array_equal(moved["target_mask"]["front"], obs["target_mask"]["front"])
    env.close()
