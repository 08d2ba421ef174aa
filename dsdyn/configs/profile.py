"""Configuration of `dsdyn profile`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dsdyn import pretrained


@dataclass(frozen=True)
class ProfileConfig:
    """What to time and how."""

    planner: Path = Path("artifacts/planner/full")
    refiner: Path | None = None
    task: str = "conveyor_pick"
    """The DynBench task whose episode the profiled loop runs (the scene sets the render and step cost)."""
    device: str = "cpu"
    iters: int = 200
    """Timed control steps (every module is timed on each; the planner on each of them as well)."""
    warmup: int = 20
    threads: int = 1
    """torch and OpenCV threads (1: what the eval and deploy loops use)."""
    delay: int = 2
    """Buffered actions the kinematics rollout runs through."""
    seed: int = 0
    out: Path = Path("artifacts/profile/run")
    overwrite: bool = False
    resume: bool = False

    def __post_init__(self) -> None:
        # a shipped policy's name (dsdyn.pretrained), resolved to its folder
        object.__setattr__(self, "planner", pretrained.resolve(self.planner, "planner"))
        object.__setattr__(self, "refiner", pretrained.resolve(self.refiner, "refiner"))


RUN_OPTIONS = ("overwrite", "resume", "out")
