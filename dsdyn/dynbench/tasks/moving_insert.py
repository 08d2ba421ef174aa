"""moving_insert: insert a held peg into the hole of a block that moves.

The hole is square, 3.6 cm across, for a 2.4 cm peg. Success: the peg's tip is at least 2 cm below
the block's top face, inside the hole.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, closeness, start_holding
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.dynamic_drop import sample_mover

PEG_RADIUS = 0.012
PEG_HALF = 0.045
PEG_BELOW_TCP = 0.02
"""The fingers hold the peg this far above its centre."""
HOLE_HALF = 0.018
BLOCK_HALF = 0.055
BLOCK_HEIGHT = 0.05
DEPTH = 0.02


def holed_block() -> str:
    """A block with a square through-hole at its centre, as four boxes."""
    w = (BLOCK_HALF - HOLE_HALF) / 2
    off = HOLE_HALF + w
    h = BLOCK_HEIGHT / 2
    rgba = 'rgba="0.2 0.75 0.3 1"'
    return "".join(
        [
            f'<geom class="mover" type="box" size="{w} {BLOCK_HALF} {h}" pos="{off} 0 {h}" {rgba}/>',
            f'<geom class="mover" type="box" size="{w} {BLOCK_HALF} {h}" pos="{-off} 0 {h}" {rgba}/>',
            f'<geom class="mover" type="box" size="{HOLE_HALF} {w} {h}" pos="0 {off} {h}" {rgba}/>',
            f'<geom class="mover" type="box" size="{HOLE_HALF} {w} {h}" pos="0 {-off} {h}" {rgba}/>',
        ]
    )


class MovingInsert(Task):
    name = "moving_insert"
    gym_id = "dynbench/MovingInsert-v0"
    instructions = (
        "insert the peg into the moving hole",
        "put the peg in the hole of the moving block",
        "insert the cylinder into the moving block",
    )
    time_limit = 240
    demo_noise = 0.3  # a precise placement (Task.demo_noise)
    tracked = ("peg", "block")
    moving = "block"
    milestone = "over_target"
    start_gripper = 0.0

    def objects_xml(self) -> str:
        peg = (
            '<body name="peg" pos="0 0 -1"><freejoint name="peg_free"/>'
            f'<geom name="peg" class="object" type="cylinder" size="{PEG_RADIUS} {PEG_HALF}" mass="0.03"'
            ' rgba="0.95 0.4 0.1 1"/></body>'
        )
        return peg + scene.mover("block", holed_block())

    def actuators_xml(self) -> str:
        return scene.mover_actuators("block")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_mover(rng, speed=(0.04, 0.1))

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        sim.set_mover("block", params["start"], params["velocity"])
        start_holding(sim, "peg", PEG_RADIUS, offset=(0, 0, -PEG_BELOW_TCP))

    def tip_depth(self, sim: Sim) -> float:
        """How far the peg's tip is below the block's top face (m)."""
        return float(0.001 + BLOCK_HEIGHT - (sim.body_pos("peg")[2] - PEG_HALF))

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        offset = np.linalg.norm((sim.body_pos("peg") - sim.body_pos("block"))[:2])
        return bool(offset < HOLE_HALF and self.tip_depth(sim) > DEPTH)

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        offset = float(np.linalg.norm((sim.body_pos("peg") - sim.body_pos("block"))[:2]))
        return {
            "peg_to_hole_xy": offset,
            "tip_depth": self.tip_depth(sim),
            "grasped": float(sim.grasped("peg")),
            "over_target": float(sim.grasped("peg") and offset < HOLE_HALF),
        }

    def potential(self, d: dict[str, float]) -> float:
        """The peg starts in hand: over the hole, then down into it; a dropped peg is no progress."""
        if not d["grasped"]:
            return 0.0
        if d["over_target"] and d["tip_depth"] > 0:
            return 2.0 + closeness(max(DEPTH - d["tip_depth"], 0.0))
        return 1.0 + closeness(d["peg_to_hole_xy"])

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return InsertExpert(self, sim, params)


class MovingInsertV1(motion.MoverV1, MovingInsert):
    """v1: the holed block starts anywhere in front of the robot, goes either way at 3-10 cm/s, slows
    under friction (0-0.03 m/s^2) and bounces off the work area's edges."""

    gym_id = "dynbench/MovingInsert-v1"
    speed = (0.03, 0.1)
    deceleration = (0.0, 0.03)


class InsertExpert(PickPlace):
    first_phase = "carry"
    held = "peg"
    hover = 0.05
    align_tolerance = 0.005

    def goal(self, horizon: float):
        pos, vel = self.predicted("block", horizon)
        tcp_z = 0.001 + BLOCK_HEIGHT - DEPTH - 0.008 + PEG_HALF + PEG_BELOW_TCP
        return np.array([pos[0], pos[1], tcp_z]), vel

    def steered(self) -> np.ndarray:
        """The peg's tip: the peg tilts a few degrees in the fingers (3-4 on the Menagerie Panda),
        enough to put the tip off the hole (6 mm of clearance) with the centre over it."""
        axis = self.sim.data.xmat[self.sim.body_id("peg")].reshape(3, 3)[:, 2]
        return self.sim.body_pos("peg") - np.sign(axis[2]) * axis * PEG_HALF

    def release(self, qtarget, pos, rot, vel):
        return self.move(qtarget, pos, rot, 0.0, velocity=vel, speed=0.2)
