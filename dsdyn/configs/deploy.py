"""Configuration of `dsdyn deploy run` and `dsdyn deploy serve-planner`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dsdyn import pretrained
from dsdyn.configs.evaluate import EVAL_SEED_BASE
from dsdyn.dynbench.spec import CONTROL_HZ
from dsdyn.runtime.methods import canonical


@dataclass(frozen=True)
class DeployConfig:
    """A real-time run of the dual-stream runtime against a robot."""

    robot: str = "sim"
    """Robot implementation: `sim` (DynBench in wall-clock time)."""
    task: str = "conveyor_pick"
    seed: int = EVAL_SEED_BASE
    """Episode seed of the simulated robot (DynBench's: evaluation seeds are 1000000 and up)."""
    planner: str = "artifacts/planner/full"
    """A planner checkpoint (runs in-process on its own thread), ws://host:port (a dsdyn planner server)
    or openpi://host:port (a policy served by openpi; see `dsdyn.runtime.openpi.OpenpiMapping`)."""
    refiner: Path | None = None
    method: str = "dsdyn"
    """Which eval method's planner handling to follow (roll-forward on or off); its refiner is optional."""
    duration_s: float = 10.0
    hz: float = CONTROL_HZ
    execute: int = 5
    """Execution horizon K: planned actions used from each chunk."""
    stop_on_done: bool = True
    """End when the task succeeds or times out."""
    record: Path | None = None
    """Write the run as a dsdyn episode (MCAP; `dsdyn info` reads it)."""
    record_rerun: Path | None = None
    summary: Path | None = None
    """Also write the summary as JSON here."""
    device: str = "cpu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", canonical(self.method))  # an earlier name, resolved
        # a shipped policy's name (dsdyn.pretrained), resolved to its folder
        object.__setattr__(self, "planner", pretrained.resolve(self.planner, "planner"))
        object.__setattr__(self, "refiner", pretrained.resolve(self.refiner, "refiner"))


@dataclass(frozen=True)
class ServeConfig:
    """A planner served over websockets."""

    planner: Path = Path("artifacts/planner/full")
    host: str = "127.0.0.1"
    """Loopback unless told otherwise: the server runs whatever the network sends it."""
    port: int = 8000
    device: str = "cpu"
    max_message: int = 4 << 20
