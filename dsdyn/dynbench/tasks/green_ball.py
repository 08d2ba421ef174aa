"""green_ball: a red and a green ball roll in together; grasp the green one.

Success: the green ball is held 8 cm above the table and the red one is not held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, staged
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.rolling_ball import LIFT, RADIUS, BallExpert, launch, sample_roll


class GreenBall(Task):
    name = "green_ball"
    gym_id = "dynbench/GreenBall-v0"
    instructions = ("grasp the green ball", "catch the green ball, not the red one", "pick up the green ball")
    time_limit = 240
    tracked = ("green", "red")
    moving = "green"
    milestone = "grasped_green"

    def objects_xml(self) -> str:
        return scene.free_ball("green", RADIUS, "0.1 0.85 0.15 1") + scene.free_ball(
            "red", RADIUS, "0.9 0.1 0.1 1"
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        green_near = bool(rng.integers(2))
        near, far = (0.40, 0.47), (0.56, 0.63)
        green = sample_roll(rng, near if green_near else far)
        red = sample_roll(rng, far if green_near else near)
        return {"green": green, "red": red}

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        launch(sim, "green", params["green"], RADIUS)
        launch(sim, "red", params["red"], RADIUS)

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return sim.body_pos("green")[2] > RADIUS + LIFT and sim.grasped("green") and not sim.grasped("red")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        return {
            "tcp_to_green": float(np.linalg.norm(sim.tcp_pos - sim.body_pos("green"))),
            "tcp_to_red": float(np.linalg.norm(sim.tcp_pos - sim.body_pos("red"))),
            "green_height": float(sim.body_pos("green")[2] - RADIUS),
            "grasped_green": float(sim.grasped("green")),
            "grasped_red": float(sim.grasped("red")),
        }

    def potential(self, d: dict[str, float]) -> float:
        """Holding the red ball is no progress."""
        if d["grasped_red"]:
            return 0.0
        return staged(d["tcp_to_green"], d["grasped_green"], max(LIFT - d["green_height"], 0.0))

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return GreenExpert(self, sim, params)


class GreenBallV1(GreenBall):
    """v1: each ball starts anywhere across the work area (one nearer the robot), rolls either way at
    10-35 cm/s and bounces off the walls at either side."""

    version = "v1"
    gym_id = "dynbench/GreenBall-v1"

    def objects_xml(self) -> str:
        return super().objects_xml() + motion.side_walls()

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        green_near = bool(rng.integers(2))
        near, far = (0.40, 0.47), (0.56, 0.63)
        green = motion.sample_roll(rng, (0.1, 0.35), near if green_near else far)
        red = motion.sample_roll(rng, (0.1, 0.35), far if green_near else near)
        return {"green": green, "red": red}


class GreenExpert(BallExpert):
    target = "green"
