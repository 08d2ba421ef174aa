"""Kinematics rollout: the rolled-forward commanded state is what the robot reaches."""

import mujoco
import numpy as np
import pytest
import torch

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.runtime.rollout import PandaKinematics, roll_forward


@pytest.mark.parametrize("delay", [1, 3, 5])
def test_rolled_state_matches_mujoco_after_executing_the_actions(delay):
    env = DynBenchEnv("rolling_can", cameras=())
    env.reset(seed=3)
    expert = env.expert()
    for _ in range(10):
        env.step(env.expert_action(expert))
    rng = np.random.default_rng(delay)
    pending = rng.uniform(
        S.ACTION_LOW * 1.5, S.ACTION_HIGH * 1.5, (delay, S.ACTION_DIM)
    )  # also out of bounds
    q_future, gripper_future = roll_forward(env.qtarget, env.gripper_cmd, pending)
    for action in pending:
        env.step(action.astype(np.float32))
    assert np.allclose(q_future, env.qtarget, atol=1e-12) and gripper_future == pytest.approx(env.gripper_cmd)

    pos, rot = PandaKinematics(dtype=torch.float64).tcp(q_future)
    data = mujoco.MjData(env.model)
    data.qpos[env.sim.arm_qpos_adr] = q_future
    mujoco.mj_kinematics(env.model, data)
    site = env.sim.tcp_site
    assert np.allclose(pos[0].numpy(), data.site_xpos[site], atol=1e-6)
    assert np.allclose(rot[0].numpy(), data.site_xmat[site].reshape(3, 3), atol=1e-6)

    hold = np.r_[np.zeros(7), env.gripper_cmd].astype(np.float32)
    for _ in range(20):  # let the servos reach the targets
        env.step(hold)
    assert np.linalg.norm(env.sim.tcp_pos - pos[0].numpy()) < 3e-3


def test_batched_kinematics_match_mujoco_on_random_configurations():
    env = DynBenchEnv("conveyor_pick", cameras=())
    q = np.random.default_rng(0).uniform(S.JOINT_LOWER, S.JOINT_UPPER, (32, 7))
    pos, _ = PandaKinematics().tcp(q)  # float32
    data = mujoco.MjData(env.model)
    for i in range(len(q)):
        data.qpos[env.sim.arm_qpos_adr] = q[i]
        mujoco.mj_kinematics(env.model, data)
        assert np.abs(pos[i].numpy() - data.site_xpos[env.sim.tcp_site]).max() < 1e-5
