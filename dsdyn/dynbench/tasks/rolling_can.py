"""rolling_can: grasp a can rolling across the table on its side.

The fingers close across the can's axis. Success: held by both fingers, 8 cm above the table.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsdyn.dynbench import motion
from dsdyn.dynbench.base import PickPlace, Task, staged, yaw_of
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.rolling_ball import launch, sample_roll

RADIUS = 0.028
HALF_LENGTH = 0.05
LIFT = 0.08


class RollingCan(Task):
    name = "rolling_can"
    gym_id = "dynbench/RollingCan-v0"
    instructions = ("grasp the rolling can", "catch the can rolling on the table", "pick up the moving can")
    time_limit = 240
    tracked = ("can",)
    moving = "can"

    def objects_xml(self) -> str:
        # The can's axis is the body's x axis, so its yaw is the axis heading.
        return (
            '<body name="can" pos="0 0 -1"><freejoint name="can_free"/>'
            f'<geom name="can" class="object" type="cylinder" size="{RADIUS} {HALF_LENGTH}" quat="0.7071 0 0.7071 0"'
            ' mass="0.08" rgba="0.1 0.35 0.95 1" condim="6" friction="1 0.005 0.00002"/>'
            f'<geom class="object" type="cylinder" size="{RADIUS * 0.7} {HALF_LENGTH + 0.002}" quat="0.7071 0 0.7071 0"'
            ' mass="0.001" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>'
            "</body>"
        )

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_roll(rng) | {"speed": float(rng.uniform(0.1, 0.25))}

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        axis = params["heading"] + math.pi / 2  # a can rolls perpendicular to its axis
        launch(sim, "can", params, RADIUS, quat=(math.cos(axis / 2), 0, 0, math.sin(axis / 2)))

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return sim.body_pos("can")[2] > RADIUS + LIFT and sim.grasped("can")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        can = sim.body_pos("can")
        return {
            "tcp_to_can": float(np.linalg.norm(sim.tcp_pos - can)),
            "can_speed": float(np.linalg.norm(sim.body_vel("can"))),
            "can_height": float(can[2] - RADIUS),
            "grasped": float(sim.grasped("can")),
        }

    def potential(self, d: dict[str, float]) -> float:
        return staged(d["tcp_to_can"], d["grasped"], max(LIFT - d["can_height"], 0.0))

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return CanExpert(self, sim, params)


class RollingCanV1(motion.RollV1, RollingCan):
    """v1: the can starts anywhere across the work area, rolls either way at 8-28 cm/s and bounces
    off the walls at either side."""

    gym_id = "dynbench/RollingCan-v1"
    speed = (0.08, 0.28)


class CanExpert(PickPlace):
    target = "can"
    grasp_offset = 0.0

    def grasp_yaw(self) -> float:
        # The body's x axis is the can's axis; as the can rolls it turns about that axis only.
        return yaw_of(self.sim.body_quat("can"))
