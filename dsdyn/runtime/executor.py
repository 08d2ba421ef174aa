"""Executing action chunks under simulated inference latency, counted in control steps.

A chunk computed from the observation at step t becomes usable at step t + delay. Schemes differ in
when inference starts and how an arriving chunk enters the action queue (the baselines of the paper):

- `sync`: the robot holds still while the planner thinks (the world keeps moving); then it runs the
  first `horizon` actions of the chunk and thinks again.
- `naive`: inference starts when `delay` actions remain in the queue, so the new chunk arrives as the
  queue runs out and replaces it from its first action (computed for a world `delay` steps old).
- `future`: as `naive`, but the policy is handed the actions that will run before its chunk arrives,
  so a future-state-aware planner can roll the robot state forward (VLASH, DSDyn).
- `streaming`: inference runs continuously on the latest observation; a chunk arriving `delay` steps
  after its observation drops its first `delay` actions and overrides the queue (DynamicVLA-style).
- `rtc`: Real-Time Chunking: inference starts as for `naive` and the policy is handed the rest of the
  current plan, to which it freezes its first `delay` actions and guides the next ones (the policy's
  business); the arriving chunk runs from index `delay`, so every action runs at the step it was
  planned for.

Nothing here knows which model is behind `policy(obs, pending) -> (H, 8) chunk`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dsdyn.errors import DsdynError
from dsdyn.registry import lookup

SCHEMES = {
    "sync": "hold still while the planner thinks",
    "naive": "new chunk replaces the queue from its first action",
    "future": "as naive, policy told the actions still to run (state roll-forward)",
    "streaming": "continuous inference; arriving chunk drops its stale actions",
    "rtc": "as naive, policy inpaints toward the rest of the current plan; runs from index delay",
}

Policy = Callable[[dict, np.ndarray], np.ndarray]
"""policy(observation, pending (n, 8)) -> chunk (H, 8). `pending` is empty for sync, naive and
streaming; for future, the `delay` actions that run before the chunk arrives; for rtc, the whole rest
of the current plan, aligned with the new chunk's steps."""


@dataclass(frozen=True)
class Schedule:
    """How chunks are executed: scheme, inference delay d and execution horizon K (control steps)."""

    scheme: str = "naive"
    delay: int = 0
    horizon: int = 5

    def __post_init__(self):
        lookup(SCHEMES, self.scheme, "execution scheme")
        if self.delay < 0 or self.horizon < 1:
            raise DsdynError(f"delay must be >= 0 and horizon >= 1 (got {self.delay}, {self.horizon})")
        if self.scheme in ("naive", "future", "rtc") and self.delay > self.horizon:
            raise DsdynError(f"a delay of {self.delay} steps needs a horizon of at least that many actions")


@dataclass
class _InFlight:
    obs_step: int
    ready_step: int
    chunk: np.ndarray


class ChunkExecutor:
    """Feeds one action per control step from chunks a policy computes under simulated latency."""

    def __init__(self, policy: Policy, schedule: Schedule):
        self.policy, self.schedule = policy, schedule
        self.reset()

    def reset(self) -> None:
        self.queue: deque[np.ndarray] = deque()
        self.tail = np.zeros((0, 8), np.float32)
        """The current chunk's actions after those queued (with the queue, what RTC inpaints toward)."""
        self.in_flight: _InFlight | None = None
        self.holds = 0
        """Steps on which no planned action was available and the arm held its targets."""
        self.chunks = 0
        self.last_chunk: np.ndarray | None = None

    def _start(self, step: int, obs: dict) -> None:
        d, scheme = self.schedule.delay, self.schedule.scheme
        queued = np.array(list(self.queue), np.float32).reshape(-1, 8)
        if scheme == "future":
            pending = queued[:d]
        elif scheme == "rtc":
            pending = np.concatenate([queued, self.tail])
        else:
            pending = np.zeros((0, 8), np.float32)
        chunk = np.asarray(self.policy(obs, pending), np.float32)
        if chunk.ndim != 2 or chunk.shape[1] != 8 or len(chunk) < self.schedule.horizon:
            raise DsdynError(
                f"policy returned a chunk of shape {chunk.shape}; need (>= {self.schedule.horizon}, 8)"
            )
        if not np.all(np.isfinite(chunk)):
            raise DsdynError(f"policy returned non-finite actions at step {step}")
        self.in_flight = _InFlight(step, step + d, chunk)
        self.chunks += 1

    def _arrive(self) -> None:
        s, chunk = self.schedule, self.in_flight.chunk
        if s.scheme == "streaming":
            self.queue, self.tail = deque(chunk[s.delay :]), chunk[len(chunk) :]
        elif s.scheme == "rtc":  # its first `delay` actions ran from the old plan while it was computed
            self.queue, self.tail = deque(chunk[s.delay : s.delay + s.horizon]), chunk[s.delay + s.horizon :]
        else:
            self.queue, self.tail = deque(chunk[: s.horizon]), chunk[s.horizon :]
        self.last_chunk = chunk
        self.in_flight = None

    def act(self, step: int, obs: dict, hold: np.ndarray) -> np.ndarray:
        """The action for control step `step`, given the observation at that step; `hold` (8) is what
        the arm does when no planned action is available (zero deltas, the last gripper command)."""
        s = self.schedule
        if self.in_flight is not None and step >= self.in_flight.ready_step:
            self._arrive()
        if self.in_flight is None:
            idle = not self.queue
            if (
                s.scheme == "streaming"
                or (s.scheme == "sync" and idle)
                or (s.scheme in ("naive", "future", "rtc") and len(self.queue) <= s.delay)
            ):
                self._start(step, obs)
                if self.in_flight.ready_step <= step:  # no latency: usable at once
                    self._arrive()
        if s.scheme == "sync" and self.in_flight is not None:
            self.holds += 1
            return hold
        if not self.queue:
            self.holds += 1
            return hold
        return self.queue.popleft()
