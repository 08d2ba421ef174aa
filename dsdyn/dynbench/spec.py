"""Units, rates and bounds of DynBench's robot interface, in one place.

Control runs at exactly 30 Hz. Physics runs at 510 Hz (17 substeps of 1/510 s) rather than 500 Hz,
because 500 Hz does not divide into 30 Hz control periods and the runtime counts latency in whole
control steps.

Action (8 floats), one per control step:
  [0:7]  joint-position-target deltas in radians, added to the commanded joint targets;
         each bounded by half the Panda's joint velocity limit times the control period.
  [7]    gripper command in [0, 1]: 0 closed, 1 fully open (0.04 m per finger). Absolute, not a delta.
         Executed binarised (open at 0.5 or more, closed below): a real gripper is opened or closed,
         and a sampled 0.4 should not leave the fingers half open.

Commanded state (what a latency-aware policy rolls forward): the 7 commanded joint targets plus the
last gripper command. The next commanded targets are clip(targets + delta, joint limits).
"""

from __future__ import annotations

import numpy as np

CONTROL_HZ = 30
N_SUBSTEPS = 17
PHYSICS_DT = 1.0 / (CONTROL_HZ * N_SUBSTEPS)
CONTROL_DT = 1.0 / CONTROL_HZ

N_JOINTS = 7
ACTION_DIM = N_JOINTS + 1

# Franka Emika Panda, from Franka's published robot parameters (rad, rad/s).
JOINT_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
JOINT_VELOCITY_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])

JOINT_DELTA_MAX = 0.5 * JOINT_VELOCITY_LIMIT * CONTROL_DT
"""Largest joint-target change per control step (rad)."""

ACTION_LOW = np.concatenate([-JOINT_DELTA_MAX, [0.0]]).astype(np.float32)
ACTION_HIGH = np.concatenate([JOINT_DELTA_MAX, [1.0]]).astype(np.float32)

FINGER_MAX_OPENING = 0.04
"""Travel of each finger (m); the gripper opens to twice this."""


def clip_action(action: np.ndarray) -> np.ndarray:
    """Clip an action to DynBench's bounds."""
    return np.clip(action, ACTION_LOW, ACTION_HIGH)


GRIPPER_OPEN_AT = 0.5
"""A gripper command at or above this opens the gripper; below it closes."""


def binarize_gripper(command: float) -> float:
    """The gripper command as executed: 1.0 (open) or 0.0 (closed)."""
    return 1.0 if float(command) >= GRIPPER_OPEN_AT else 0.0
