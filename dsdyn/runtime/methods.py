"""The methods `dsdyn eval` compares: a planner variant plus an execution scheme, plus for some a
Res-Refiner (rows of the paper).

The planner ablations (no-flow, no-future, direct-flow, frame-stack) run without a refiner: they isolate
the planner's inputs. Two keep one, as the paper's ablation rows do: dsdyn-no-future-rl is its "DSDyn w/o
Future" (a refiner on the planner without future-state awareness: the paper's RL one, or DAgger's as
train-refiner makes by default) and dsdyn-no-flow-refined its "w/o Flow" (the default refiner on the
no-flow planner, whose planner alone is VLASH's policy), which the DynBench table (benchmarks/eval_table.sh)
and, for w/o Future, the state track's study (benchmarks/latency_study.sh) train.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    """How one method acts: which planner variant it expects and how its chunks are executed."""

    description: str
    scheme: str | None
    """Execution scheme (see dsdyn.runtime.executor); None for the scripted expert."""
    variant: str | None
    """The planner variant the method needs (`train-planner --variant`)."""
    rollout: bool = False
    """Hand the planner the commanded state rolled forward over the delay (future-state awareness)."""
    refiners: tuple[str, ...] = ()
    """The refiner modes the method runs (`train-refiner --mode`); empty for none."""
    label: str = ""
    """Its name in the paper's tables and in our plots' legends."""


METHODS: dict[str, Method] = {
    "expert": Method(
        "scripted expert with privileged state, no latency (upper bound)", None, None, label="Expert"
    ),
    "pi05": Method(
        "synchronous: the robot holds still while the plain planner thinks",
        "sync",
        "base",
        label="PI0.5 (sync)",
    ),
    "naive": Method(
        "asynchronous: each new chunk replaces the queue from its first action",
        "naive",
        "base",
        label="Naive async",
    ),
    "dynamicvla": Method(
        "continuous inference; an arriving chunk drops its stale actions",
        "streaming",
        "base",
        label="DynamicVLA",
    ),
    "rtc": Method(
        "Real-Time Chunking: inpaint toward the current plan, frozen delayed prefix",
        "rtc",
        "base",
        label="RTC",
    ),
    "vlash": Method(
        "RGB planner trained with time shift, given the rolled-forward state (dsdyn without flow)",
        "future",
        "no-flow",
        True,
        label="VLASH",
    ),
    "dsdyn": Method(
        "full planner (RGB + polar flow + time shift), rolled-forward state, Res-Refiner trained by "
        "DAgger (train-refiner's default)",
        "future",
        "full",
        True,
        ("dagger",),
        label="DSDyn",
    ),
    "dsdyn-rl": Method(
        "dsdyn with the paper's Res-Refiner, trained by RLPD (train-refiner --mode rl)",
        "future",
        "full",
        True,
        ("rl",),
        label="DSDyn (RL refiner)",
    ),
    "dsdyn-sft": Method(
        "dsdyn with a refiner trained by SFT on residual labels",
        "future",
        "full",
        True,
        ("sft",),
        label="DSDyn (SFT refiner)",
    ),
    "dsdyn-no-future": Method(
        "dsdyn without time shift or roll-forward", "naive", "no-future", label="w/o Future (no refiner)"
    ),
    "dsdyn-no-future-rl": Method(
        "dsdyn without time shift or roll-forward, with a Res-Refiner trained on that planner",
        "naive",
        "no-future",
        refiners=("dagger", "rl"),
        label="w/o Future",
    ),
    "dsdyn-no-flow-refined": Method(
        "dsdyn without flow: the no-flow planner rolled forward, with a Res-Refiner trained on it by DAgger",
        "future",
        "no-flow",
        True,
        ("dagger",),
        label="w/o Flow",
    ),
    "dsdyn-no-refiner": Method("dsdyn's planner alone", "future", "full", True, label="w/o Refiner"),
    "dsdyn-direct-flow": Method(
        "dsdyn with 2-channel flow instead of the polar image",
        "future",
        "direct-flow",
        True,
        label="direct flow",
    ),
    "dsdyn-frame-stack": Method(
        "dsdyn with the past frame instead of flow", "future", "frame-stack", True, label="frame stack"
    ),
}

ALIASES = {"dsdyn-no-flow": "vlash", "refiner-sft": "dsdyn-sft"}
"""Earlier names, still accepted: dsdyn without flow is VLASH's policy (the no-flow planner, rolled
forward), so the two rows were one policy evaluated twice; the SFT-refined method follows dsdyn-*."""


def canonical(name: str) -> str:
    """A method's name, an earlier name (ALIASES) resolved."""
    return ALIASES.get(name, name)
