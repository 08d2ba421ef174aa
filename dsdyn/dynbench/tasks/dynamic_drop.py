"""dynamic_drop: the robot holds a cube; release it into a container moving across the table.

Success: the cube rests inside the container's walls and is no longer held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, closeness, start_holding
from dsdyn.dynbench.sim import Sim

CUBE_HALF = 0.02
INNER = 0.065
WALL = 0.07
RELEASE_Z = 0.16


def sample_mover(
    rng: np.random.Generator, speed=(0.06, 0.15), x=(0.45, 0.6), y=(0.22, 0.32)
) -> dict[str, Any]:
    """A mover entering from one side and crossing the work area at a constant speed."""
    side = float(rng.choice([-1.0, 1.0]))
    return {
        "start": [float(rng.uniform(*x)), float(side * rng.uniform(*y))],
        "velocity": [float(rng.uniform(-0.02, 0.02)), float(-side * rng.uniform(*speed))],
    }


class DynamicDrop(Task):
    name = "dynamic_drop"
    gym_id = "dynbench/DynamicDrop-v0"
    instructions = (
        "drop the cube into the moving container",
        "release the cube into the box as it passes",
        "put the cube in the moving bin",
    )
    time_limit = 200
    tracked = ("cube", "container")
    moving = "container"
    milestone = "over_target"
    start_gripper = 0.0

    def objects_xml(self) -> str:
        return scene.free_box("cube", CUBE_HALF, "0.95 0.8 0.1 1") + scene.mover(
            "container", scene.ring_walls("container", INNER, WALL, 0.01, "0.1 0.3 0.9 1")
        )

    def actuators_xml(self) -> str:
        return scene.mover_actuators("container")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_mover(rng)

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        sim.set_mover("container", params["start"], params["velocity"])
        start_holding(sim, "cube", CUBE_HALF)

    def inside(self, sim: Sim) -> bool:
        cube, box = sim.body_pos("cube"), sim.body_pos("container")
        return bool(np.linalg.norm((cube - box)[:2]) < INNER - CUBE_HALF * 0.5 and cube[2] < WALL)

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return self.inside(sim) and not sim.grasped("cube")

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        cube, box = sim.body_pos("cube"), sim.body_pos("container")
        return {
            "cube_to_container_xy": float(np.linalg.norm((cube - box)[:2])),
            "cube_height": float(cube[2]),
            "inside": float(self.inside(sim)),
            "grasped": float(sim.grasped("cube")),
            "over_target": float(
                sim.grasped("cube") and np.linalg.norm((cube - box)[:2]) < INNER - CUBE_HALF * 0.5
            ),
        }

    def potential(self, d: dict[str, float]) -> float:
        """The cube starts in hand: over the container, then let go over it (falling in); let go
        elsewhere is no progress."""
        if d["grasped"]:
            return 1.0 + closeness(d["cube_to_container_xy"])
        return 2.0 if d["inside"] or d["cube_to_container_xy"] < INNER - CUBE_HALF * 0.5 else 0.0

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return DropExpert(self, sim, params)


class DynamicDropV1(motion.MoverV1, DynamicDrop):
    """v1: the container starts anywhere in front of the robot, goes either way at 5-20 cm/s, slows
    under friction (0-0.05 m/s^2) and bounces off the work area's edges."""

    gym_id = "dynbench/DynamicDrop-v1"
    speed = (0.05, 0.2)
    deceleration = (0.0, 0.05)


class DropExpert(PickPlace):
    first_phase = "carry"
    held = "cube"
    hover = 0.04

    def goal(self, horizon: float):
        pos, vel = self.predicted("container", horizon)
        return np.array([pos[0], pos[1], RELEASE_Z]), vel
