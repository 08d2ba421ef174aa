"""Future-state awareness at run time: the commanded state rolled forward through buffered actions.

A planner trained with time shift expects the robot state d steps ahead, where d is its inference
latency in control steps. The commanded state (joint targets and gripper command, see
`dsdyn.dynbench.spec`) evolves exactly as the environment integrates actions, so rolling it forward
needs no model of the arm's dynamics; the end-effector pose of that future state comes from forward
kinematics of our Panda (`dsdyn.dynbench.kinematics`).
"""

from __future__ import annotations

import numpy as np

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.kinematics import PandaKinematics

__all__ = ["PandaKinematics", "roll_forward"]


def roll_forward(qtarget: np.ndarray, gripper_cmd: float, actions: np.ndarray) -> tuple[np.ndarray, float]:
    """Commanded state after applying `actions` (n, 8) in order, exactly as DynBenchEnv.step does."""
    q = np.asarray(qtarget, np.float64).copy()
    gripper = float(gripper_cmd)
    for action in np.asarray(actions, np.float64).reshape(-1, S.ACTION_DIM):
        a = S.clip_action(action)
        q = np.clip(q + a[:7], S.JOINT_LOWER, S.JOINT_UPPER)
        gripper = S.binarize_gripper(a[7])
    return q, gripper
