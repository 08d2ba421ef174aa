"""The nine DynBench tasks, by name."""

from __future__ import annotations

from dsdyn.dynbench.base import Task
from dsdyn.dynbench.tasks.conveyor_pick import ConveyorPick
from dsdyn.dynbench.tasks.conveyor_sort import ConveyorSort
from dsdyn.dynbench.tasks.dynamic_drop import DynamicDrop
from dsdyn.dynbench.tasks.dynamic_stack import DynamicStack
from dsdyn.dynbench.tasks.green_ball import GreenBall
from dsdyn.dynbench.tasks.mobile_pour import MobilePour
from dsdyn.dynbench.tasks.moving_insert import MovingInsert
from dsdyn.dynbench.tasks.rolling_ball import RollingBall
from dsdyn.dynbench.tasks.rolling_can import RollingCan
from dsdyn.registry import lookup

TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        ConveyorPick,
        DynamicDrop,
        DynamicStack,
        MobilePour,
        ConveyorSort,
        MovingInsert,
        RollingBall,
        RollingCan,
        GreenBall,
    )
}

TASK_OF_INSTRUCTION: dict[str, str] = {text: name for name, cls in TASKS.items() for text in cls.instructions}
"""The task each instruction belongs to (every task's paraphrases are its own)."""


def make_task(name: str) -> Task:
    """A task instance by name (raises UnknownName listing the valid ones)."""
    return lookup(TASKS, name, "task")()


def resolve_tasks(spec: str) -> list[str]:
    """Task names from a comma-separated list, or 'all'."""
    if spec == "all":
        return list(TASKS)
    names = [n.strip() for n in spec.split(",") if n.strip()]
    for n in names:
        lookup(TASKS, n, "task")
    return names
