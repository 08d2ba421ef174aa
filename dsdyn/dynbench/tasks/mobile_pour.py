"""mobile_pour: pour the "water" (four small balls) from a held cup into a cup that moves.

The robot holds the source cup by its handle, with the cup beside the fingers, and pours by tilting
the hand about the handle's axis. Success: at least three of the four balls are inside the moving cup.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import PickPlace, Task, closeness, start_holding, top_down
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.dynamic_drop import sample_mover

N_BALLS = 4
BALL_RADIUS = 0.008
CUP_INNER = 0.022
CUP_HEIGHT = 0.06
HANDLE_REACH = 0.06
"""Distance from the handle's grip point to the cup's axis, along the hand's x axis (m)."""
HANDLE_Z = 0.035
TARGET_INNER = 0.065
TARGET_HEIGHT = 0.07
POUR_Z = 0.001 + TARGET_HEIGHT + 0.16 + HANDLE_Z
"""TCP height while pouring: high enough that the tilted hand clears the moving cup's rim."""
MOST = 3


class MobilePour(Task):
    name = "mobile_pour"
    gym_id = "dynbench/MobilePour-v0"
    instructions = (
        "pour the water into the moving cup",
        "pour the balls into the cup as it moves",
        "empty your cup into the moving cup",
    )
    time_limit = 240
    demo_noise = 0.3  # a precise placement (Task.demo_noise)
    tracked = ("cup", "target", *(f"ball{i}" for i in range(N_BALLS)))
    moving = "target"
    milestone = "over_target"
    start_gripper = 0.0

    def objects_xml(self) -> str:
        handle = (
            f'<geom name="handle" class="object" type="box" size="0.02 0.005 0.012"'
            f' pos="{-HANDLE_REACH + 0.002} 0 {HANDLE_Z}" rgba="0.9 0.9 0.9 1" mass="0.01"/>'
            f'<geom class="object" type="box" size="0.018 0.004 0.006" pos="{-CUP_INNER - 0.02} 0 {HANDLE_Z}"'
            ' rgba="0.9 0.9 0.9 1" mass="0.002"/>'
        )
        cup = (
            '<body name="cup" pos="0 0 -1"><freejoint name="cup_free"/>'
            + scene.ring_walls("cup", CUP_INNER, CUP_HEIGHT, 0.005, "0.9 0.9 0.9 1", cls="object").replace(
                'class="object"', 'class="object" mass="0.004"'
            )
            + handle
            + "</body>"
        )
        # "Water": frictionless balls (condim 1 wins every contact of theirs, through priority), so
        # they flow out of the tilted cup instead of jamming against its walls and each other, and
        # the solver has one row per contact instead of three (half the cost of a control step).
        balls = "".join(
            scene.free_ball(f"ball{i}", BALL_RADIUS, "0.2 0.6 1 1", mass=0.003).replace(
                'condim="6" friction="1 0.005 0.00002"',
                'condim="1" friction="0.05 0.001 0.00001" priority="1"',
            )
            for i in range(N_BALLS)
        )
        target = scene.mover(
            "target", scene.ring_walls("target", TARGET_INNER, TARGET_HEIGHT, 0.008, "0.95 0.5 0.1 1")
        )
        return cup + balls + target

    def actuators_xml(self) -> str:
        return scene.mover_actuators("target")

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_mover(rng, speed=(0.04, 0.1), x=(0.5, 0.6))

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        sim.set_mover("target", params["start"], params["velocity"])
        start_holding(sim, "cup", 0.005, offset=(HANDLE_REACH, 0, -HANDLE_Z))
        base = sim.body_pos("cup")
        for i in range(N_BALLS):
            dx, dy = (0.009 if i % 2 else -0.009), (0.009 if i // 2 else -0.009)
            sim.set_free(f"ball{i}", base + [dx, dy, 0.008 + BALL_RADIUS + 0.002])
        sim.step(30)

    def balls_in_target(self, sim: Sim) -> int:
        centre = sim.body_pos("target")
        count = 0
        for i in range(N_BALLS):
            ball = sim.body_pos(f"ball{i}")
            count += bool(np.linalg.norm((ball - centre)[:2]) < TARGET_INNER and ball[2] < TARGET_HEIGHT)
        return count

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return self.balls_in_target(sim) >= MOST

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        cup_z = sim.data.xmat[sim.body_id("cup")].reshape(3, 3)[:, 2]
        cup_to_target = float(np.linalg.norm((sim.body_pos("cup") - sim.body_pos("target"))[:2]))
        return {
            "balls_in_target": float(self.balls_in_target(sim)),
            "cup_to_target_xy": cup_to_target,
            "tilt": float(math.acos(np.clip(cup_z[2], -1, 1))),
            "grasped": float(sim.grasped("cup")),
            "over_target": float(sim.grasped("cup") and cup_to_target < TARGET_INNER),
        }

    def potential(self, d: dict[str, float]) -> float:
        """The cup starts in hand: over the target, then each ball poured in."""
        if d["balls_in_target"]:
            return 2.0 + d["balls_in_target"] / MOST
        return 1.0 + closeness(d["cup_to_target_xy"]) if d["grasped"] else 0.0

    def expert(self, sim: Sim, params: dict[str, Any]) -> PickPlace:
        return PourExpert(self, sim, params)


class MobilePourV1(motion.MoverV1, MobilePour):
    """v1: the moving cup starts anywhere in front of the robot, goes either way at 3-10 cm/s, slows
    under friction (0-0.03 m/s^2) and bounces off the work area's edges."""

    gym_id = "dynbench/MobilePour-v1"
    speed = (0.03, 0.1)
    deceleration = (0.0, 0.03)


class PourExpert(PickPlace):
    """Bring the cup over the moving target, tilt it about the handle's axis, then level it again."""

    first_phase = "carry"
    hover = 0.04
    release_steps = 40
    poured_tilt = 2.2
    pour_hold = 20
    tipped = 0
    tilt_rate = 0.07
    max_tilt = 2.4
    spill_offset = 0.06

    def carry_yaw(self) -> float:
        return 0.0

    def goal(self, horizon: float):
        pos, vel = self.predicted("target", horizon)
        # Tilting about +x spills toward -y, and the balls leave the lip and fall a little way:
        # hold the cup on the +y side of the target so they land in its middle.
        return np.array([pos[0] - HANDLE_REACH, pos[1] + self.spill_offset, POUR_Z]), vel

    def released(self) -> bool:
        # Pour until the cup has been tipped past `poured_tilt` for `pour_hold` steps (the arm tilts
        # more slowly while it also chases a fast cup), then level it again.
        cup_up = self.sim.data.xmat[self.sim.body_id("cup")].reshape(3, 3)[2, 2]
        self.tipped = self.tipped + 1 if math.acos(np.clip(cup_up, -1, 1)) > self.poured_tilt else 0
        return self.tipped >= self.pour_hold or self.phase_steps >= 3 * self.release_steps

    def release(self, qtarget, pos, rot, vel):
        tilt = min(self.max_tilt, self.tilt_rate * self.phase_steps)
        c, s = math.cos(tilt), math.sin(tilt)
        about_x = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        return self.move(qtarget, pos, top_down(0.0) @ about_x, 0.0, velocity=vel, speed=0.3)

    def policy(self, qtarget):
        action = super().policy(qtarget)
        if self.phase == "retreat":
            action[7] = 0.0  # keep the cup
        return action
