"""conveyor_sort: two cubes, each red or blue, ride the belt; put each in the bin of its colour.

Success: every cube rests inside the bin of its own colour and is no longer held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dsdyn.dynbench import motion, scene
from dsdyn.dynbench.base import Expert, PickPlace, Task, closeness, yaw_of
from dsdyn.dynbench.sim import Sim
from dsdyn.dynbench.tasks.conveyor_pick import CUBE_HALF, RIDE_Z

N_OBJECTS = 2
COLOURS = {"red": "0.9 0.1 0.1 1", "blue": "0.1 0.3 0.95 1"}
BINS = {"red": (0.26, -0.28), "blue": (0.26, 0.28)}
BIN_INNER = 0.085
BIN_WALL = 0.06
GAP = 0.2
RELEASE_Z = 0.16


class ConveyorSort(Task):
    name = "conveyor_sort"
    gym_id = "dynbench/ConveyorSort-v0"
    instructions = (
        "sort the cubes on the conveyor into the bins of their colour",
        "put each red cube in the red bin and each blue cube in the blue bin",
        "sort the moving cubes by colour",
    )
    time_limit = 420
    demo_noise = 0.3  # a precise placement (Task.demo_noise)
    tracked = tuple(f"obj{i}" for i in range(N_OBJECTS))
    moving = "obj0"
    context_dim = N_OBJECTS
    gap: float = GAP
    """Distance along the belt between consecutive cubes at the start (m)."""

    def context(self, params: dict[str, Any]) -> np.ndarray:
        """Each cube's colour: +1 red, -1 blue."""
        return np.array([1.0 if c == "red" else -1.0 for c in params["colours"]], np.float32)

    def objects_xml(self) -> str:
        # Each cube's colour is set per episode on geom_rgba; the XML colour is a placeholder.
        cubes = "".join(scene.free_box(f"obj{i}", CUBE_HALF, COLOURS["red"]) for i in range(N_OBJECTS))
        bins = "".join(
            f'<body name="bin_{c}" pos="{x} {y} 0">'
            + scene.ring_walls(f"bin_{c}", BIN_INNER, BIN_WALL, 0.01, COLOURS[c], cls="static")
            + "</body>"
            for c, (x, y) in BINS.items()
        )
        return scene.belt() + cubes + bins

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        direction = float(rng.choice([-1.0, 1.0]))
        return {
            "speed": float(rng.uniform(0.05, 0.1)),
            "direction": direction,
            "start_y": float(-direction * rng.uniform(0.3, 0.36)),
            "colours": [str(rng.choice(list(COLOURS))) for _ in range(N_OBJECTS)],
            "x_offsets": [float(rng.uniform(-0.025, 0.025)) for _ in range(N_OBJECTS)],
            "yaws": [float(rng.uniform(-0.5, 0.5)) for _ in range(N_OBJECTS)],
        }

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        velocity = params["speed"] * params["direction"]
        sim.model.geom_surfacevel[sim.model.geom("belt").id, :3] = [0.0, velocity, 0.0]
        for i, colour in enumerate(params["colours"]):
            rgba = [float(v) for v in COLOURS[colour].split()]
            sim.model.geom_rgba[sim.model.geom(f"obj{i}").id] = rgba
            y = params["start_y"] - params["direction"] * self.gap * i
            yaw = params["yaws"][i]
            sim.set_free(
                f"obj{i}",
                [scene.BELT_X + params["x_offsets"][i], y, RIDE_Z + 0.001],
                [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
                linvel=[0, velocity, 0],
            )

    def in_bin(self, sim: Sim, i: int, colour: str) -> bool:
        cube, (x, y) = sim.body_pos(f"obj{i}"), BINS[colour]
        return bool(np.hypot(cube[0] - x, cube[1] - y) < BIN_INNER - 0.5 * CUBE_HALF and cube[2] < BIN_WALL)

    def sorted_count(self, sim: Sim, params: dict[str, Any]) -> int:
        return sum(
            self.in_bin(sim, i, c) and not sim.grasped(f"obj{i}") for i, c in enumerate(params["colours"])
        )

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        return self.sorted_count(sim, params) == N_OBJECTS

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        wrong = sum(
            self.in_bin(sim, i, other)
            for i, c in enumerate(params["colours"])
            for other in COLOURS
            if other != c
        )
        return {
            "sorted": float(self.sorted_count(sim, params)),
            "in_wrong_bin": float(wrong),
            "tcp_to_nearest": float(min(np.linalg.norm(sim.tcp_pos - sim.body_pos(b)) for b in self.tracked)),
            "grasped": float(any(sim.grasped(b) for b in self.tracked)),
        }

    def potential(self, d: dict[str, float]) -> float:
        """A stage per cube sorted, and within it half for reaching the nearest cube, half for holding it."""
        within = 1.0 if d["grasped"] else closeness(d["tcp_to_nearest"])
        return d["sorted"] + 0.5 * within

    def expert(self, sim: Sim, params: dict[str, Any]) -> Expert:
        return SortExpert(self, sim, params)


class ConveyorSortV1(ConveyorSort):
    """v1: the pair of cubes starts anywhere along the belt's middle, the belt runs either way at
    3-9 cm/s and changes speed once, 0.5-4 s in."""

    version = "v1"
    gym_id = "dynbench/ConveyorSort-v1"

    gap = 0.15
    """Closer than v0's, so the second cube is still on the belt at 1.5x its fastest speed."""

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        belt = motion.sample_belt(rng, speed=(0.03, 0.09), change=(0.5, 4.0))
        # The pair's centre, not the leading cube, is drawn alike for both directions: which of two cubes
        # leads is for the motion to tell.
        return belt | {
            "start_y": float(rng.uniform(-0.1, 0.1) + belt["direction"] * self.gap / 2),
            "colours": [str(rng.choice(list(COLOURS))) for _ in range(N_OBJECTS)],
            "x_offsets": [float(rng.uniform(-0.025, 0.025)) for _ in range(N_OBJECTS)],
            "yaws": [float(rng.uniform(-0.5, 0.5)) for _ in range(N_OBJECTS)],
        }

    def before_step(self, sim: Sim, params: dict[str, Any]) -> None:
        motion.drive_belt(sim, params)


class BinPlace(PickPlace):
    """Pick one cube off the belt and drop it into the bin of its colour."""

    hover = 0.05
    """Low, to fit two cubes in the time limit; at 4 cm the Menagerie Panda's longer fingers struck the
    second cube on the way in (its conveyor_sort 85%, 98% at 5 cm; the built-in arm 99 -> 100%)."""

    def __init__(self, task, sim, params, index: int):
        self.target = f"obj{index}"
        # Two cubes of one colour go side by side, so the second does not land on the first.
        x, y = BINS[params["colours"][index]]
        self.bin = (x + (0.035 if index % 2 else -0.035), y)
        super().__init__(task, sim, params)

    def grasp_yaw(self) -> float:
        return yaw_of(self.sim.body_quat(self.target))

    def goal(self, horizon: float):
        return np.array([*self.bin, RELEASE_Z]), np.zeros(3)


class SortExpert(Expert):
    """Sort the cubes in the order they come down the belt."""

    def __init__(self, task, sim, params):
        super().__init__(task, sim, params)
        self.index = 0
        self.current = BinPlace(task, sim, params, 0)

    def policy(self, qtarget: np.ndarray) -> np.ndarray:
        done = self.current.phase == "retreat" and self.current.phase_steps > 6
        if done and self.index + 1 < N_OBJECTS:
            self.index += 1
            self.current = BinPlace(self.task, self.sim, self.params, self.index)
        self.phase = f"obj{self.index}:{self.current.phase}"
        return self.current.act(qtarget)
