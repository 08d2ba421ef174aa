"""The nine DynBench tasks, by name and version.

`conveyor_pick` names the task in the latest version (v1), `conveyor_pick-v0` in v0; `all` is every
task in v1, `all-v0` every task in v0. A task keeps its name, bodies and success check across
versions: only the episodes it draws (and how its movers move) differ, see docs/dynbench.md.
"""

from __future__ import annotations

from dsdyn.dynbench.base import LATEST, Task
from dsdyn.dynbench.tasks.conveyor_pick import ConveyorPick, ConveyorPickV1
from dsdyn.dynbench.tasks.conveyor_sort import ConveyorSort, ConveyorSortV1
from dsdyn.dynbench.tasks.dynamic_drop import DynamicDrop, DynamicDropV1
from dsdyn.dynbench.tasks.dynamic_stack import DynamicStack, DynamicStackV1
from dsdyn.dynbench.tasks.green_ball import GreenBall, GreenBallV1
from dsdyn.dynbench.tasks.mobile_pour import MobilePour, MobilePourV1
from dsdyn.dynbench.tasks.moving_insert import MovingInsert, MovingInsertV1
from dsdyn.dynbench.tasks.rolling_ball import RollingBall, RollingBallV1
from dsdyn.dynbench.tasks.rolling_can import RollingCan, RollingCanV1
from dsdyn.errors import DsdynError
from dsdyn.registry import lookup

VERSIONS: dict[str, dict[str, type[Task]]] = {
    version: {cls.name: cls for cls in classes}
    for version, classes in {
        "v0": (
            ConveyorPick,
            DynamicDrop,
            DynamicStack,
            MobilePour,
            ConveyorSort,
            MovingInsert,
            RollingBall,
            RollingCan,
            GreenBall,
        ),
        "v1": (
            ConveyorPickV1,
            DynamicDropV1,
            DynamicStackV1,
            MobilePourV1,
            ConveyorSortV1,
            MovingInsertV1,
            RollingBallV1,
            RollingCanV1,
            GreenBallV1,
        ),
    }.items()
}
"""Every version's tasks by name."""

TASKS: dict[str, type[Task]] = VERSIONS[LATEST]
"""The latest version's tasks by name (their bodies and instructions are every version's)."""

TASK_OF_INSTRUCTION: dict[str, str] = {text: name for name, cls in TASKS.items() for text in cls.instructions}
"""The task each instruction belongs to (every task's paraphrases are its own)."""


def _split(spec: str) -> tuple[str, str]:
    """(name, version) of `name` or `name-vN`."""
    name, _, version = spec.rpartition("-")
    if name and version in VERSIONS:
        return name, version
    if name and version.startswith("v") and version[1:].isdigit():
        raise DsdynError(f"unknown DynBench version {version!r} in {spec!r}; valid: {', '.join(VERSIONS)}")
    return spec, LATEST


def task_class(spec: str, kind: str = "task") -> type[Task]:
    """The task class of `name` (latest version) or `name-vN` (raises UnknownName listing the valid ones,
    calling the name a `kind`)."""
    name, version = _split(spec)
    return lookup(VERSIONS[version], name, kind)


def make_task(spec: str) -> Task:
    """A task instance by name (`conveyor_pick`, `conveyor_pick-v0`)."""
    return task_class(spec)()


def resolve_tasks(spec: str) -> list[str]:
    """Task ids (`Task.id`: the latest version's bare, others suffixed) from a comma-separated list of
    names, or 'all' / 'all-vN'."""
    names = [n.strip() for n in spec.split(",") if n.strip()]
    out: list[str] = []
    for n in names:
        base, version = _split(n)
        chosen = list(VERSIONS[version]) if base == "all" else [lookup(VERSIONS[version], base, "task").name]
        out += [task_class(f"{c}-{version}")().id for c in chosen]
    return out
