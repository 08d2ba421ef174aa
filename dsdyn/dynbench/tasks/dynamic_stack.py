"""dynamic_stack: pick a cube and stack it on another cube that moves.

Success: the small cube rests on top of the moving one (centres within 2 cm in the table plane)
and is no longer held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, staged, yaw_of
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.dynamic_drop import sample_mover

TOP_HALF = 0.02
BASE_HALF = 0.03
BASE_TOP = 0.001 + 2 * BASE_HALF


class DynamicStack(Task):
    name = "dynamic_stack"
    gym_id = "dynbench/DynamicStack-v0"
    instructions = (
        "stack the blue cube on the moving yellow cube",
        "put the blue block on top of the moving block",
        "place the small cube on the moving cube",
    )
    time_limit = 300
    demo_noise = 0.3  # a precise placement (Task.demo_noise)
    tracked = ("cube", "base")
    moving = "base"

    def objects_xml(self) -> str:
        base = (
            f'<geom name="base" class="mover" type="box" size="{BASE_HALF} {BASE_HALF} {BASE_HALF}"'
            f' pos="0 0 {BASE_HALF}" rgba="0.95 0.85 0.1 1"/>'
        )
        return scene.free_box("cube", TOP_HALF, "0.1 0.3 0.95 1") + scene.mover("base", base)

    def actuators_xml(self) -> str:
        return scene.mover_actuators("base")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_mover(rng, speed=(0.04, 0.1), x=(0.5, 0.62), y=(0.25, 0.35)) | {
            "cube": [float(rng.uniform(0.38, 0.46)), float(rng.uniform(-0.12, 0.12))],
            "cube_yaw": float(rng.uniform(-0.6, 0.6)),
        }

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        sim.set_mover("base", params["start"], params["velocity"])
        yaw = params["cube_yaw"]
        sim.set_free("cube", [*params["cube"], TOP_HALF + 0.0005], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])

    def stacked(self, sim: Sim) -> bool:
        cube, base = sim.body_pos("cube"), sim.body_pos("base")
        height = cube[2] - BASE_TOP
        return bool(np.linalg.norm((cube - base)[:2]) < 0.02 and TOP_HALF * 0.6 < height < TOP_HALF * 1.5)

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return self.stacked(sim) and not sim.grasped("cube")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        cube, base = sim.body_pos("cube"), sim.body_pos("base")
        return {
            "tcp_to_cube": float(np.linalg.norm(sim.tcp_pos - cube)),
            "cube_to_base_xy": float(np.linalg.norm((cube - base)[:2])),
            "stacked": float(self.stacked(sim)),
            "grasped": float(sim.grasped("cube")),
        }

    def potential(self, d: dict[str, float]) -> float:
        placed = d["stacked"] and not d["grasped"]
        return 2.0 if placed else staged(d["tcp_to_cube"], d["grasped"], d["cube_to_base_xy"])

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return StackExpert(self, sim, params)


class DynamicStackV1(motion.MoverV1, DynamicStack):
    """v1: the base cube starts anywhere in front of the robot, goes either way at 3-12 cm/s and
    bounces off the work area's edges."""

    gym_id = "dynbench/DynamicStack-v1"
    speed = (0.03, 0.12)
    start_x = (0.5, 0.62)

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return super().sample(rng) | {
            "cube": [float(rng.uniform(0.38, 0.46)), float(rng.uniform(-0.12, 0.12))],
            "cube_yaw": float(rng.uniform(-0.6, 0.6)),
        }


class StackExpert(PickPlace):
    target = "cube"

    def grasp_yaw(self) -> float:
        return yaw_of(self.sim.body_quat("cube"))

    def goal(self, horizon: float):
        pos, vel = self.predicted("base", horizon)
        return np.array([pos[0], pos[1], BASE_TOP + TOP_HALF + 0.006 + self.grasp_offset]), vel
