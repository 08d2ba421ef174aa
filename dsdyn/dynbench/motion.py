"""DynBench v1's motion: what no single frame tells.

In v0 a target's direction follows from the side it starts on and its speed is constant and narrow, so
one frame and the task's prior say where it will be. In v1 every mover starts anywhere in view and
goes either way at a speed drawn over a range of 3x or more, and in most tasks the motion changes
during the episode: the belt changes speed, a container slows under friction, movers and balls bounce
off the edges of the work area. Each kind is a pure function of an episode's parameters and the
simulated time, so an episode replays exactly from its seed, and each kind scales with the latency
study's speed scale (`scale_speeds`: the parameters are named `speed` and `velocity`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dsdyn.dynbench.sim import Sim

MOVER_BOX = ((0.40, 0.66), (-0.28, 0.28))
"""The x and y range (m) a v1 mover stays in: at an edge its velocity across it reverses (a bounce),
which keeps every mover within the arm's reach for the whole episode."""
WALL_Y = 0.36
"""|y| (m) of the inner face of the walls v1's rolling objects bounce off."""


def either_way(rng: np.random.Generator, speed: tuple[float, float], spread: float) -> list[float]:
    """A planar velocity along +y or -y (a fair coin, whatever the start), `spread` rad off that axis,
    at a speed drawn uniformly from `speed` (m/s)."""
    heading = float(rng.choice([-1.0, 1.0])) * math.pi / 2 + float(rng.uniform(-spread, spread))
    s = float(rng.uniform(*speed))
    return [s * math.cos(heading), s * math.sin(heading)]


# --- the belt: one change of speed ---------------------------------------------------------------
def sample_belt(
    rng: np.random.Generator, speed: tuple[float, float], change: tuple[float, float]
) -> dict[str, Any]:
    """A belt running either way at one speed, changing at a time drawn from `change` (s) to another
    speed drawn from the same range (the same direction)."""
    return {
        "speed": float(rng.uniform(*speed)),
        "direction": float(rng.choice([-1.0, 1.0])),
        "change": {"time": float(rng.uniform(*change)), "speed": float(rng.uniform(*speed))},
    }


def belt_velocity(params: dict[str, Any], time: float) -> float:
    """The belt's signed speed along y at `time` (s)."""
    speed = params["change"]["speed"] if time >= params["change"]["time"] else params["speed"]
    return speed * params["direction"]


def drive_belt(sim: Sim, params: dict[str, Any], belt: str = "belt") -> None:
    """Set the belt's surface velocity for the coming control step."""
    sim.model.geom_surfacevel[sim.model.geom(belt).id, :3] = [0.0, belt_velocity(params, sim.data.time), 0.0]


# --- movers: friction and bounces ----------------------------------------------------------------
def sample_mover(
    rng: np.random.Generator,
    speed: tuple[float, float],
    x: tuple[float, float] = (0.45, 0.6),
    y: tuple[float, float] = (-0.15, 0.15),
    deceleration: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    """A mover starting anywhere in (x, y), going either way, slowing at a constant deceleration drawn
    from `deceleration` (m/s^2, friction) and bouncing off the edges of MOVER_BOX."""
    return {
        "start": [float(rng.uniform(*x)), float(rng.uniform(*y))],
        "velocity": either_way(rng, speed, 0.3),
        "deceleration": float(rng.uniform(*deceleration)),
    }


def drive_mover(sim: Sim, name: str, params: dict[str, Any]) -> None:
    """Command the mover's velocity for the coming control step: its current heading, the initial
    speed less the friction's loss so far, reversed across an edge of MOVER_BOX it has reached."""
    qpos, _, act = sim.mover_ids(name)
    pos, vel = sim.data.qpos[qpos], sim.data.ctrl[act].copy()
    speed0 = float(np.hypot(*params["velocity"]))
    speed = max(speed0 - params["deceleration"] * sim.data.time, 0.0)
    norm = float(np.hypot(*vel))
    vel = vel * (speed / norm) if norm > 1e-9 else vel
    for k, (lo, hi) in enumerate(MOVER_BOX):
        if (pos[k] <= lo and vel[k] < 0) or (pos[k] >= hi and vel[k] > 0):
            vel[k] = -vel[k]
    sim.data.ctrl[act] = vel


# --- rolling objects: walls to bounce off ---------------------------------------------------------
def sample_roll(
    rng: np.random.Generator, speed: tuple[float, float], x: tuple[float, float] = (0.42, 0.6)
) -> dict[str, Any]:
    """A roll starting anywhere across the work area, either way, slightly angled."""
    vx, vy = either_way(rng, speed, 0.3)
    return {
        "start": [float(rng.uniform(*x)), float(rng.uniform(-0.2, 0.2))],
        "speed": float(np.hypot(vx, vy)),
        "heading": float(math.atan2(vy, vx)),
    }


def side_walls() -> str:
    """Two low walls along x at |y| = WALL_Y that rolling objects bounce off (restitution through a
    stiff, lightly damped contact), in view of the front camera."""
    half = 0.01
    return "".join(
        f'<geom name="wall_{side}" class="static" type="box" size="0.2 {half} 0.025"'
        f' pos="0.52 {sign * (WALL_Y + half)} 0.025" rgba="0.75 0.75 0.78 1" solref="-6000 -2"/>'
        for side, sign in (("left", 1), ("right", -1))
    )


# --- v1 of a task, as a mixin before its v0 class ---------------------------------------------------
class MoverV1:
    """v1 of a task whose `moving` body is a mover: it starts anywhere in front of the robot, goes either
    way at a speed drawn from `speed`, slows at a deceleration drawn from `deceleration` and bounces off
    MOVER_BOX's edges."""

    version = "v1"
    speed: tuple[float, float]
    deceleration: tuple[float, float] = (0.0, 0.0)
    start_x: tuple[float, float] = (0.45, 0.6)
    moving: str

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_mover(rng, self.speed, x=self.start_x, deceleration=self.deceleration)

    def before_step(self, sim: Sim, params: dict[str, Any]) -> None:
        drive_mover(sim, self.moving, params)


class RollV1:
    """v1 of a task rolling its `moving` body: it starts anywhere across the work area, rolls either
    way at a speed drawn from `speed` and bounces off the walls at either side."""

    version = "v1"
    speed: tuple[float, float]

    def objects_xml(self) -> str:
        return super().objects_xml() + side_walls()  # type: ignore[misc]

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return sample_roll(rng, self.speed)
