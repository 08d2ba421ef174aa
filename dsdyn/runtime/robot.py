"""The robot interface of the real-time runtime, and its one implementation here: DynBench in
wall-clock time.

A robot implements `Robot`: `start()` before the first command, `observe()` returns the newest
observation (a dict as DynBenchEnv's: camera images, `qpos`, `qtarget`, `gripper`, `gripper_cmd`,
`instruction`, ...), `act(action)` sends one 8-float action (7 joint-target deltas in rad, gripper
in [0, 1]; see `dsdyn.dynbench.spec`), `limits()` gives the bounds the runtime enforces, `close()`
releases it. Real hardware plugs in by implementing these five methods: e.g. `observe` reads the
cameras and the arm's joint state, `act` adds the deltas to the commanded joint targets and sends
them to the arm's position controller at the control rate.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv


class Robot(Protocol):
    def start(self) -> None: ...
    def observe(self) -> dict[str, Any]: ...
    def act(self, action: np.ndarray) -> None: ...
    def limits(self) -> dict[str, np.ndarray]: ...
    def close(self) -> None: ...


def dynbench_limits() -> dict[str, np.ndarray]:
    """Action bounds (the per-step joint rate limits and the gripper range) and joint limits."""
    return {
        "action_low": S.ACTION_LOW,
        "action_high": S.ACTION_HIGH,
        "joint_lower": S.JOINT_LOWER,
        "joint_upper": S.JOINT_UPPER,
    }


def safe_action(action: np.ndarray, qtarget: np.ndarray, limits: dict[str, np.ndarray]) -> np.ndarray:
    """Clip an action to the rate limits and so that the commanded joints stay inside their limits."""
    a = np.clip(np.asarray(action, np.float64), limits["action_low"], limits["action_high"])
    q = np.asarray(qtarget, np.float64)
    a[:7] = np.clip(q + a[:7], limits["joint_lower"], limits["joint_upper"]) - q
    return a.astype(np.float32)


class SimRobot:
    """A DynBench task advanced in wall-clock time at the control rate.

    Simulated time follows the wall clock: when `act` comes late, the control periods that passed
    without a command are simulated first with the arm holding its targets (as a real arm would), so
    a slow controller sees the world move on. `late_steps` counts those periods.
    """

    def __init__(self, task: str, seed: int = 0, image_size: int = 64, hz: float = S.CONTROL_HZ):
        self.env = DynBenchEnv(task, image_size=image_size)
        self.obs, self.info = self.env.reset(seed=seed)
        self.seed, self.period = seed, 1.0 / hz
        self.t0: float | None = None
        self.late_steps = 0
        self.terminated = self.truncated = False

    def start(self) -> None:
        self.t0 = time.monotonic()

    def observe(self) -> dict[str, Any]:
        return self.obs

    def limits(self) -> dict[str, np.ndarray]:
        return dynbench_limits()

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    def _step(self, action: np.ndarray) -> None:
        self.obs, _, self.terminated, self.truncated, self.info = self.env.step(action)

    def act(self, action: np.ndarray) -> None:
        if self.t0 is None:
            self.start()
        due = int((time.monotonic() - self.t0) / self.period)  # periods that have begun by now
        hold = np.r_[np.zeros(7), self.env.gripper_cmd].astype(np.float32)
        while self.env.steps < due and not self.done:
            self._step(hold)
            self.late_steps += 1
        if not self.done:
            self._step(action)

    def close(self) -> None:
        self.env.close()
