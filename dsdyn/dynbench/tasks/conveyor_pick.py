"""conveyor_pick: a cube rides a conveyor belt; grasp it and lift it 10 cm.

Success: the cube is held by both fingers with its centre at least 10 cm above where it rode.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, staged, yaw_of
from dsdyn.dynbench.sim import Sim

CUBE_HALF = 0.025
RIDE_Z = scene.BELT_TOP + CUBE_HALF
LIFT = 0.10


class ConveyorPick(Task):
    name = "conveyor_pick"
    gym_id = "dynbench/ConveyorPick-v0"
    instructions = (
        "pick up the cube on the conveyor",
        "grab the moving cube and lift it",
        "pick the red cube off the belt",
    )
    time_limit = 240
    tracked = ("cube",)
    moving = "cube"

    def objects_xml(self) -> str:
        return scene.belt() + scene.free_box("cube", CUBE_HALF, "0.9 0.1 0.1 1")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        direction = float(rng.choice([-1.0, 1.0]))
        return {
            "speed": float(rng.uniform(0.08, 0.2)),
            "direction": direction,
            "start_y": float(-direction * rng.uniform(0.3, 0.4)),
            "x_offset": float(rng.uniform(-0.03, 0.03)),
            "yaw": float(rng.uniform(-0.5, 0.5)),
        }

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        velocity = params["speed"] * params["direction"]
        sim.model.geom_surfacevel[sim.model.geom("belt").id, :3] = [0.0, velocity, 0.0]
        yaw = params["yaw"]
        sim.set_free(
            "cube",
            [scene.BELT_X + params["x_offset"], params["start_y"], RIDE_Z + 0.001],
            [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
            linvel=[0, velocity, 0],
        )

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return sim.body_pos("cube")[2] > RIDE_Z + LIFT and sim.grasped("cube")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        cube = sim.body_pos("cube")
        return {
            "tcp_to_cube": float(np.linalg.norm(sim.tcp_pos - cube)),
            "cube_height": float(cube[2] - RIDE_Z),
            "grasped": float(sim.grasped("cube")),
        }

    def potential(self, d: dict[str, float]) -> float:
        return staged(d["tcp_to_cube"], d["grasped"], max(LIFT - d["cube_height"], 0.0))

    def expert(self, sim: Sim, params: dict[str, Any]) -> ConveyorPickExpert:
        return ConveyorPickExpert(self, sim, params)


class ConveyorPickV1(ConveyorPick):
    """v1: the cube starts anywhere along the belt's middle, the belt runs either way at 5-18 cm/s
    and changes speed once, 0.3-2 s in."""

    version = "v1"
    gym_id = "dynbench/ConveyorPick-v1"

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return motion.sample_belt(rng, speed=(0.05, 0.18), change=(0.3, 2.0)) | {
            "start_y": float(rng.uniform(-0.12, 0.12)),
            "x_offset": float(rng.uniform(-0.03, 0.03)),
            "yaw": float(rng.uniform(-0.5, 0.5)),
        }

    def before_step(self, sim: Sim, params: dict[str, Any]) -> None:
        motion.drive_belt(sim, params)


class ConveyorPickExpert(PickPlace):
    target = "cube"

    def grasp_yaw(self) -> float:
        return yaw_of(self.sim.body_quat("cube"))
