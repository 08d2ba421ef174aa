"""Our Panda: its kinematics are Franka's published DH chain; the Menagerie option fails clearly."""

import math
import os

import mujoco
import numpy as np
import pytest

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.robot import FLANGE_D, HAND_TO_TCP, PANDA_DH, ROBOTS, RobotUnavailable
from dsdyn.dynbench.sim import build_model, robot_model
from dsdyn.registry import UnknownName


def dh_tcp(q: np.ndarray) -> np.ndarray:
    """TCP position from the modified DH table, written out independently of the MJCF builder."""
    T = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, q):
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        T = T @ np.array(
            [[ct, -st, 0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d], [0, 0, 0, 1]]
        )
    return (T @ np.array([0, 0, FLANGE_D + HAND_TO_TCP, 1]))[:3]


def test_tcp_matches_the_dh_chain_on_random_configurations():
    model = build_model("", "", ROBOTS["panda"])
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    site = model.site("tcp").id
    adr = [model.jnt_qposadr[model.joint(f"joint{i}").id] for i in range(1, 8)]
    for _ in range(20):
        q = rng.uniform(S.JOINT_LOWER, S.JOINT_UPPER)
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        assert np.allclose(data.site_xpos[site], dh_tcp(q), atol=1e-6)


def test_joint_limits_are_franka_s_in_radians():
    model = build_model("", "", ROBOTS["panda"])
    ranges = np.array([model.jnt_range[model.joint(f"joint{i}").id] for i in range(1, 8)])
    assert np.allclose(ranges[:, 0], S.JOINT_LOWER) and np.allclose(ranges[:, 1], S.JOINT_UPPER)


def test_servos_track_a_held_target():
    from dsdyn.dynbench.env import DynBenchEnv

    env = DynBenchEnv("conveyor_pick", cameras=())
    obs, _ = env.reset(seed=0)
    for _ in range(15):
        obs, *_ = env.step(np.r_[np.zeros(7), 1.0].astype(np.float32))
    assert np.abs(obs["qpos"] - obs["qtarget"]).max() < 2e-3


def test_menagerie_without_the_package_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(RobotUnavailable, match="no panda.xml.*--robot panda"):
        ROBOTS["menagerie"].build()
    with pytest.raises(UnknownName, match="Did you mean 'panda'"):
        robot_model("pandas")


@pytest.mark.skipif(not os.environ.get("MENAGERIE_ROOT"), reason="needs MENAGERIE_ROOT (franka_emika_panda/)")
def test_menagerie_panda_has_our_kinematics_and_runs_a_task():
    """With the Menagerie model available: its TCP matches our DH model's, and an expert succeeds on it."""
    from dsdyn.dynbench.env import DynBenchEnv

    ours, theirs = build_model("", "", ROBOTS["panda"]), build_model("", "", ROBOTS["menagerie"])
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(S.JOINT_LOWER, S.JOINT_UPPER)
        tcp = []
        for model in (ours, theirs):
            data = mujoco.MjData(model)
            data.qpos[[model.jnt_qposadr[model.joint(f"joint{i}").id] for i in range(1, 8)]] = q
            mujoco.mj_kinematics(model, data)
            tcp.append(data.site_xpos[model.site("tcp").id].copy())
        assert np.allclose(*tcp, atol=1e-6)
    env = DynBenchEnv("conveyor_pick", robot="menagerie", cameras=())
    env.reset(seed=0)
    expert = env.expert()
    for _ in range(env.task.time_limit):
        _, _, terminated, truncated, _ = env.step(env.expert_action(expert))
        if terminated or truncated:
            break
    assert terminated
