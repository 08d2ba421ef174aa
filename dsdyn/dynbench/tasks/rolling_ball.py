"""rolling_ball: grasp a ball rolling across the table.

Success: the ball is held by both fingers at least 8 cm above the table.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, roll_velocity, staged
from dsdyn.dynbench.sim import Sim

RADIUS = 0.03
LIFT = 0.08


def sample_roll(rng: np.random.Generator, x_range=(0.42, 0.6)) -> dict[str, Any]:
    """A roll entering the work area from one side, slightly angled, at 0.12-0.3 m/s."""
    side = float(rng.choice([-1.0, 1.0]))
    return {
        "start": [float(rng.uniform(*x_range)), float(side * rng.uniform(0.3, 0.4))],
        "speed": float(rng.uniform(0.12, 0.3)),
        "heading": float(-side * math.pi / 2 + rng.uniform(-0.25, 0.25)),
    }


def launch(sim: Sim, body: str, roll: dict[str, Any], radius: float, quat=(1, 0, 0, 0)) -> None:
    linvel, angvel = roll_velocity(roll["speed"], roll["heading"], radius)
    sim.set_free(body, [*roll["start"], radius + 0.0005], quat, linvel, angvel)


class RollingBall(Task):
    name = "rolling_ball"
    gym_id = "dynbench/RollingBall-v0"
    instructions = (
        "grasp the rolling ball",
        "catch the ball rolling across the table",
        "pick up the moving ball",
    )
    time_limit = 240
    tracked = ("ball",)
    moving = "ball"

    def objects_xml(self) -> str:
        return scene.free_ball("ball", RADIUS, "1 0.45 0 1")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_roll(rng)

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        launch(sim, "ball", params, RADIUS)

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return sim.body_pos("ball")[2] > RADIUS + LIFT and sim.grasped("ball")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        ball = sim.body_pos("ball")
        return {
            "tcp_to_ball": float(np.linalg.norm(sim.tcp_pos - ball)),
            "ball_speed": float(np.linalg.norm(sim.body_vel("ball"))),
            "ball_height": float(ball[2] - RADIUS),
            "grasped": float(sim.grasped("ball")),
        }

    def potential(self, d: dict[str, float]) -> float:
        return staged(d["tcp_to_ball"], d["grasped"], max(LIFT - d["ball_height"], 0.0))

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return BallExpert(self, sim, params)


class RollingBallV1(motion.RollV1, RollingBall):
    """v1: the ball starts anywhere across the work area, rolls either way at 10-35 cm/s and bounces
    off the walls at either side."""

    gym_id = "dynbench/RollingBall-v1"
    speed = (0.1, 0.35)


class BallExpert(PickPlace):
    target = "ball"
    grasp_offset = 0.0
