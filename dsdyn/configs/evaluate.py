"""Configuration of `dsdyn eval`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dsdyn import pretrained
from dsdyn.runtime.methods import canonical

SPLITS: dict[str, int] = {"dev": 1_000_000, "test": 50_000_000}
"""DynBench's evaluation splits by the first seed of each: episode i of a run on a split uses seed
SPLITS[split] + seed + i, far from demonstration and refiner seeds (checked). `dev` is what recipes
and options are chosen on (every training-time rollout uses it); `test` is only reported."""
SPLIT_SPAN = 10_000_000
"""Seeds a split holds: seed + episodes stays within it, so no seed is in two splits."""
EVAL_SEED_BASE = SPLITS["dev"]
"""The first dev seed: what training-time rollouts and the tools that choose use."""


def split_seeds(split: str, seed: int, episodes: int) -> range:
    """The seeds of `episodes` episodes from `seed` on `split` (a ValueError past the split's span)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    if seed < 0 or seed + episodes > SPLIT_SPAN:
        raise ValueError(f"--seed {seed} with {episodes} episodes leaves the {split} split (0..{SPLIT_SPAN})")
    return range(SPLITS[split] + seed, SPLITS[split] + seed + episodes)


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate and how."""

    method: str = "dsdyn"
    scheme: str | None = None
    """Run the method's planner under this execution scheme instead of its own (sync, naive,
    streaming, rtc, future; the state rolled forward only with future): the same planner, executed
    another way, recorded as METHOD@SCHEME. None: the method's own."""
    planner: Path | str | None = None
    """Planner checkpoint (a train-planner output folder) or openpi://host:port (a policy served by
    openpi, see `dsdyn.runtime.openpi.OpenpiMapping`); not needed for `expert`."""
    refiner: Path | None = None
    """Res-Refiner checkpoint (a train-refiner output folder), for methods with a refiner."""
    tasks: tuple[str, ...] = ("all",)
    episodes: int = 50
    """Trials per task and delay."""
    delays: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Inference latency in control steps."""
    execute: int = 5
    """Execution horizon K: actions used from each chunk (0: max(delay, 1) at each delay, the
    smallest that hides the delay: the latency study's K)."""
    speed_scale: float = 1.0
    """Every object speed times this (the difficulty axis; 1: the benchmark's speeds)."""
    seed: int = 0
    """First seed within the split."""
    split: str = "dev"
    """dev (choose recipes and options on it) or test (report on it, never choose): see SPLITS."""
    perturb: str | None = None
    """Camera perturbation, e.g. occlusion=0.2, target-occlusion=0.5, low-light, high-light, noise, blink
    (occlusion=0.2@wrist: that camera only), or on state object-noise, object-bias."""
    auto_exposure: bool = False
    """Scale every camera's frame back to the light of the planner's training images where its
    reference camera's grey level is off by more than 10% (a change of light, a blink; clean frames
    pass untouched), before flow and perception (`dsdyn.models.exposure.AutoExposure`)."""
    hold_dark_frames: bool = False
    """Stand a camera's last good frame in for a much darker one, up to 6 in a row (a blink;
    `dsdyn.runtime.agent.DarkFrameHold`)."""
    hold_hidden_target: bool = False
    """Carry the perception's estimate of the moving target through the readings where its keypoint
    says it is out of sight, at its last velocity, up to 3 s (`dsdyn.runtime.agent.HiddenTargetHold`)."""
    record_rerun: int = 0
    """Save this many episodes as Rerun recordings."""
    video: int = 0
    """Write mp4s of this many episodes per task (OUT/videos: the cameras and the polar flow side by
    side, the method, delay and time in the corner, the outcome at the end)."""
    out: Path = Path("artifacts/eval/run")
    workers: int = 1
    lockstep: int = 10
    """Episodes of one task and delay that a worker steps side by side, the planner's perception read
    in one batch for them at each step (`dsdyn.runtime.closed_loop.play_lockstep`): at 10, 1.26-1.65x fewer
    seconds a control step on a CPU (`benchmarks/eval_lockstep.py`). The groups are fixed by
    the trial list, so results do not depend on --workers; they differ from another `lockstep` by
    float rounding. 1: one episode at a time."""
    device: str = "cpu"
    overwrite: bool = False
    resume: bool = False

    def execution(self, delay: int) -> int:
        """The execution horizon K used at `delay`."""
        return self.execute or max(delay, 1)

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", canonical(self.method))  # an earlier name, resolved
        # a shipped policy's name (dsdyn.pretrained), resolved to its folder
        object.__setattr__(self, "planner", pretrained.resolve(self.planner, "planner"))
        object.__setattr__(self, "refiner", pretrained.resolve(self.refiner, "refiner"))


RUN_OPTIONS = ("workers", "overwrite", "resume", "out", "device", "record_rerun", "video")
