"""Executing action chunks under simulated inference latency, counted in control steps.

A chunk computed from the observation at step t becomes usable at step t + delay. Schemes differ in
when inference starts and how an arriving chunk enters the action queue (the baselines of the paper):

- `sync`: the robot holds still while the planner thinks (the world keeps moving); then it runs the
  first `execute` (K) actions of the chunk and thinks again.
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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dsdyn.errors import DsdynError
from dsdyn.registry import lookup


@dataclass(frozen=True)
class Scheme:
    """One execution scheme, as the three rules `ChunkQueue` follows."""

    description: str
    starts: Literal["empty", "delay", "always"]
    """When inference starts: "empty" (nothing left to run), "delay" (no more than `delay` actions
    left, so the chunk arrives as the queue runs out) or "always" (whenever none is in flight)."""
    hands: Literal["nothing", "queued", "plan"]
    """What the policy is handed: "nothing", "queued" (the `delay` actions that run before its chunk
    arrives: state roll-forward) or "plan" (the rest of the current plan: RTC inpainting)."""
    runs: Literal["first", "fresh", "after-delay"]
    """Which of an arriving chunk's actions run: "first" (its first K, or d if more, from step t + d:
    computed for the world at t but run as if it were now), "fresh" (every one still in the future,
    chunk[i] at step t + i: the stale prefix dropped) or "after-delay" (indices d .. d + K - 1 at
    steps t + d ..: each at the step it was planned for)."""

    @property
    def needs_horizon_over_delay(self) -> bool:
        """Whether K must cover the delay (else the queue runs dry before the next chunk)."""
        return self.starts == "delay"


SCHEMES: dict[str, Scheme] = {
    "sync": Scheme("hold still while the planner thinks", "empty", "nothing", "first"),
    "naive": Scheme("new chunk replaces the queue from its first action", "delay", "nothing", "first"),
    "future": Scheme(
        "as naive, policy told the actions still to run (state roll-forward)", "delay", "queued", "first"
    ),
    "streaming": Scheme(
        "continuous inference; arriving chunk drops its stale actions", "always", "nothing", "fresh"
    ),
    "rtc": Scheme(
        "as naive, policy inpaints toward the rest of the current plan; runs from index delay",
        "delay",
        "plan",
        "after-delay",
    ),
}


def scheme(name: str) -> Scheme:
    """The scheme of that name (unknown names list the valid ones)."""
    return lookup(SCHEMES, name, "execution scheme")


Policy = Callable[[dict, np.ndarray], np.ndarray]
"""policy(observation, pending (n, 8)) -> chunk (H, 8). `pending` is empty for sync, naive and
streaming; for future, the `delay` actions that run before the chunk arrives; for rtc, the whole rest
of the current plan, aligned with the new chunk's steps."""


@dataclass(frozen=True)
class Schedule:
    """How chunks are executed: scheme, inference delay d and execution horizon K (control steps)."""

    scheme: str = "naive"
    delay: int = 0
    execute: int = 5

    def __post_init__(self):
        rules = scheme(self.scheme)
        if self.delay < 0 or self.execute < 1:
            raise DsdynError(f"delay must be >= 0 and execute >= 1 (got {self.delay}, {self.execute})")
        if rules.needs_horizon_over_delay and self.delay > self.execute:
            raise DsdynError(
                f"a delay of {self.delay} steps needs an execution horizon K (execute) of at least as many"
            )


class ChunkQueue:
    """The scheduling core that eval and deploy share: planned actions keyed by the control step they
    are meant for, and a scheme's three rules - when inference starts (`due`), what the policy is
    handed (`pending`) and how an arriving chunk enters the buffer (`arrive`). It has no clock: the
    caller says which step it is and what the delay is (fixed and simulated in eval, measured in
    deploy), so the same arrival times give the same actions wherever it runs.

    A chunk computed from the observation at step t, for a delay of d steps, is laid out from step
    t + d (sync, naive, future: its first action is the first to run) or from step t (streaming, rtc:
    the actions planned for the steps that passed while it computed are dropped, or for rtc were
    frozen to the old plan). It replaces what was buffered from where it starts writing; actions
    meant for steps already past when it arrives (a late reply) are dropped and counted.
    """

    def __init__(self, name: str, execute: int):
        self.name, self.rules, self.execute = name, scheme(name), execute
        self.reset()

    def reset(self) -> None:
        self.actions: dict[int, np.ndarray] = {}
        """What runs, by control step."""
        self.plan: dict[int, np.ndarray] = {}
        """Every action of the latest chunk by the step it was planned for (what RTC inpaints toward)."""

    def remaining(self, step: int) -> int:
        return sum(1 for s in self.actions if s >= step)

    def due(self, step: int, delay: int) -> bool:
        """Whether inference should start at `step` (the caller has none in flight)."""
        if self.rules.starts == "always":
            return True
        left = self.remaining(step)
        return left == 0 if self.rules.starts == "empty" else left <= delay

    def queued(self, step: int) -> np.ndarray:
        """The actions queued to run from `step` on, in order (n, 8)."""
        return self._run(self.actions, step)

    def pending(self, step: int, delay: int) -> np.ndarray:
        """What the policy is handed with an observation at `step` (see `Policy`)."""
        if self.rules.hands == "queued":
            return self._run(self.actions, step, stop=step + delay)
        if self.rules.hands == "plan":
            return self._run(self.plan, step)
        return np.zeros((0, 8), np.float32)

    @staticmethod
    def _run(actions: dict[int, np.ndarray], step: int, stop: int | None = None) -> np.ndarray:
        """The consecutive actions from `step` (up to `stop`), (n, 8)."""
        out = []
        while step in actions and (stop is None or step < stop):
            out.append(actions[step])
            step += 1
        return np.array(out, np.float32).reshape(-1, 8)

    def arrive(self, chunk: np.ndarray, obs_step: int, delay: int, step: int) -> int:
        """Enter `chunk`, computed from the observation at `obs_step` for a delay of `delay` steps, at
        control step `step`; returns how many of its actions came too late to run."""
        runs = self.rules.runs
        first = obs_step + (delay if runs == "first" else 0)  # the step chunk[0] is laid out at
        if runs == "fresh":
            lo, hi = 0, len(chunk)
        elif runs == "after-delay":
            lo, hi = delay, delay + self.execute
        else:  # at least `delay` actions, so the queue lasts until the next chunk can arrive
            lo, hi = 0, max(self.execute, delay)
        self.plan = {first + i: a for i, a in enumerate(chunk)}
        self.actions = {s: a for s, a in self.actions.items() if step <= s < first + lo}
        late = 0
        for i in range(lo, min(hi, len(chunk))):
            if first + i < step:
                late += 1
            else:
                self.actions[first + i] = chunk[i]
        return late

    def take(self, step: int) -> np.ndarray | None:
        """The action planned for `step`, if any (anything meant for an earlier step is dropped)."""
        for s in [s for s in self.actions if s < step]:
            del self.actions[s]
        return self.actions.pop(step, None)


def check_chunk(chunk: np.ndarray, execute: int, step: int) -> np.ndarray:
    """`chunk` as float32 (H, 8), or DsdynError saying what is wrong with what the policy returned."""
    chunk = np.asarray(chunk, np.float32)
    if chunk.ndim != 2 or chunk.shape[1] != 8 or len(chunk) < execute:
        raise DsdynError(f"policy returned a chunk of shape {chunk.shape}; need (>= {execute}, 8)")
    if not np.all(np.isfinite(chunk)):
        raise DsdynError(f"policy returned non-finite actions at step {step}")
    return chunk


@dataclass
class _InFlight:
    obs_step: int
    ready_step: int
    chunk: np.ndarray


class ChunkExecutor:
    """Feeds one action per control step from chunks a policy computes under simulated latency: the
    `ChunkQueue` with a chunk arriving exactly `delay` steps after its observation."""

    def __init__(self, policy: Policy, schedule: Schedule):
        self.policy, self.schedule = policy, schedule
        self.queue = ChunkQueue(schedule.scheme, schedule.execute)
        self.reset()

    def reset(self) -> None:
        self.queue.reset()
        self.in_flight: _InFlight | None = None
        self.holds = 0
        """Steps on which no planned action was available and the arm held its targets."""
        self.chunks = 0
        self.last_chunk: np.ndarray | None = None

    def _start(self, step: int, obs: dict) -> None:
        d = self.schedule.delay
        chunk = check_chunk(self.policy(obs, self.queue.pending(step, d)), self.schedule.execute, step)
        self.in_flight = _InFlight(step, step + d, chunk)
        self.chunks += 1

    def _arrive(self, step: int) -> None:
        flight = self.in_flight
        self.queue.arrive(flight.chunk, flight.obs_step, self.schedule.delay, step)
        self.last_chunk = flight.chunk
        self.in_flight = None

    def plans_at(self, step: int) -> bool:
        """Whether `act` at control step `step` calls the policy (what a caller that reads several
        episodes' observations together asks first). It takes in a chunk due by then, as `act` would
        first thing at that step."""
        if self.in_flight is not None and step >= self.in_flight.ready_step:
            self._arrive(step)
        return self.in_flight is None and self.queue.due(step, self.schedule.delay)

    def act(self, step: int, obs: dict, hold: np.ndarray) -> np.ndarray:
        """The action for control step `step`, given the observation at that step; `hold` (8) is what
        the arm does when no planned action is available (zero deltas, the last gripper command)."""
        if self.plans_at(step):
            self._start(step, obs)
            if self.in_flight.ready_step <= step:  # no latency: usable at once
                self._arrive(step)
        action = self.queue.take(step)
        if action is None:
            self.holds += 1
            return hold
        return action
