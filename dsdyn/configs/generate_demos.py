"""Configuration of `dsdyn generate-demos`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from dsdyn.runtime.methods import canonical


@dataclass(frozen=True)
class GenerateDemosConfig:
    """How to record scripted-expert demonstrations."""

    out: Path = Path("data/demos")
    """Dataset folder: one MCAP per episode under OUT/<task>/, plus manifest.json and config.json."""
    tasks: tuple[str, ...] = ("conveyor_pick",)
    """Task names (see `dsdyn.dynbench.tasks.TASKS`)."""
    episodes: int = 10
    """Episodes per task; episode i uses seed + i."""
    seed: int = 0
    image_size: int = 64
    """Camera images are image_size x image_size RGB."""
    cameras: tuple[str, ...] = ("front", "wrist")
    robot: str = "panda"
    """Robot model: 'panda' (ours, built in) or 'menagerie' (needs the mujoco-menagerie package)."""
    image_format: str = "png"
    """png keeps exact pixels (optical flow needs them); jpeg is about 4x smaller."""
    action_noise: float | None = None
    """Noise injection (DART): the executed joint deltas get Gaussian noise of this fraction of their
    bound, while the expert's clean action is what is recorded, so demos show recoveries (0: none).
    None: each task's own (`Task.demo_noise`: 0.6, and 0.3 on the precise placements), the headline
    planner's recipe. An MLP on object state went from 40% to 75% success on conveyor_pick with 0.3."""
    task_noise: tuple[tuple[str, float], ...] = ()
    """Per-task exceptions to `action_noise`, (task, noise) pairs."""
    policy: Path | None = None
    """DAgger (Ross et al., 2011): a planner checkpoint that drives the arm, as `method` runs it at
    delay 0, while the expert labels every step; the states the policy visits become demonstrations
    (failed episodes included: their labels are the expert's). None: the expert drives."""
    method: str = ""
    """The eval method the policy runs as (empty: its variant's planner alone)."""
    execute: int = 5
    """Execution horizon K the policy runs with: as eval's --execute (0: one action per chunk)."""
    beta: float = 0.5
    """DAgger's mixture: on each step the expert's action is executed with this probability, the
    policy's otherwise (with --policy only)."""
    workers: int = 1
    """Processes; results are identical for any number."""
    overwrite: bool = False
    resume: bool = False

    def noise_of(self, task: str) -> float:
        """The DART noise of `task`'s episodes."""
        if task in dict(self.task_noise):
            return dict(self.task_noise)[task]
        if self.action_noise is not None:
            return self.action_noise
        from dsdyn.dynbench.tasks import task_class  # the simulator, only once a recording is planned

        return task_class(task).demo_noise

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", canonical(self.method))  # an earlier name, resolved


RUN_OPTIONS = ("workers", "overwrite", "resume", "out")
"""Fields that change how a run goes, not what it makes (they may differ on --resume)."""
LEGACY = {"action_noise": 0.0, "task_noise": []}
"""What settings were before they existed (folders made then lack them): no noise injection."""

DEMO_PRESETS: dict[str, GenerateDemosConfig] = {
    "debug": GenerateDemosConfig(episodes=2),
    "cpu": GenerateDemosConfig(episodes=100),
    "paper": GenerateDemosConfig(episodes=100, image_size=224),
}


def with_overrides(cfg: GenerateDemosConfig, **overrides) -> GenerateDemosConfig:
    """A copy of `cfg` with the given fields replaced (None values are ignored)."""
    return replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
