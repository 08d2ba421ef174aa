"""The dual-stream runtime in wall-clock time: a fast loop at the control rate, a planner on its own.

Every period the fast loop takes the newest observation, updates the planner's motion input, takes
the planned action buffered for this control step (holding the arm if there is none), adds the
refiner's residual, clips the result to the robot's limits and sends it. The buffer and the method's
execution scheme are eval's (`dsdyn.runtime.executor.ChunkQueue`: when inference starts, what the
planner is handed, how its chunk enters the buffer), with the delay d measured instead of simulated:
the planner latency in control periods (p90 of the recent replies, rounded up, with a margin). A
chunk that arrives later than planned loses its stale first actions; one that never arrives leaves
the arm holding when the buffer runs out (an underrun; for the sync scheme, its thinking time).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dsdyn.dynbench.spec import CONTROL_HZ
from dsdyn.runtime.agent import planner_call
from dsdyn.runtime.executor import ChunkQueue
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.runtime.methods import Method
from dsdyn.runtime.planners import AsyncPlanner, Reply, Request
from dsdyn.runtime.robot import Robot, safe_action

Refiner = Callable[[dict, np.ndarray], np.ndarray]


@dataclass
class LoopStats:
    """What a deploy run measured."""

    periods_s: list[float] = field(default_factory=list)
    work_ms: list[float] = field(default_factory=list)
    refiner_ms: list[float] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    server_ms: list[float] = field(default_factory=list)
    missed_deadlines: int = 0
    underruns: int = 0
    startup_holds: int = 0
    chunks: int = 0
    planner_errors: int = 0
    stale_dropped: int = 0

    def summary(self, hz: float) -> dict[str, Any]:
        def pct(values, q):
            return float(np.percentile(values, q)) if values else None

        periods = np.array(self.periods_s) * 1e3
        target = 1e3 / hz
        return {
            "steps": len(self.work_ms),
            "loop_hz": float(1e3 / periods.mean()) if len(periods) else None,
            "jitter_ms_std": float(periods.std()) if len(periods) else None,
            "jitter_ms_p99": pct(np.abs(periods - target).tolist(), 99),
            "work_ms_median": pct(self.work_ms, 50),
            "work_ms_p99": pct(self.work_ms, 99),
            "refiner_ms_median": pct(self.refiner_ms, 50),
            "missed_deadlines": self.missed_deadlines,
            "planner_latency_ms_median": pct(self.latencies_ms, 50),
            "planner_latency_ms_p90": pct(self.latencies_ms, 90),
            "server_infer_ms_median": pct(self.server_ms, 50),
            "chunks": self.chunks,
            "underruns": self.underruns,
            "startup_holds": self.startup_holds,
            "stale_actions_dropped": self.stale_dropped,
            "planner_errors": self.planner_errors,
        }


class DualStreamController:
    """The fast loop around a robot, an asynchronous planner and an optional refiner."""

    def __init__(
        self,
        robot: Robot,
        planner: AsyncPlanner,
        method: Method,
        refiner: Refiner | None = None,
        hz: float = CONTROL_HZ,
        execute: int = 5,
        margin: float = 0.2,
    ):
        cfg = planner.cfg
        self.robot, self.planner, self.method, self.refiner = robot, planner, method, refiner
        self.hz, self.period, self.margin = hz, 1.0 / hz, margin
        self.execute = min(execute, cfg.horizon)
        self.inputs = PlannerInputs(cfg)
        self.queue = ChunkQueue(method.scheme, self.execute)
        self.cfg = cfg
        self.limits = robot.limits()
        self.stats = LoopStats()
        self.recent_latency: deque[float] = deque(maxlen=10)
        self.step = 0
        self.last_planned = np.zeros(8, np.float32)
        self.last_residual = np.zeros(8, np.float32)

    # --- the slow stream's bookkeeping ------------------------------------------------------
    @property
    def delay(self) -> int:
        """Planner latency in control steps, from the recent measured latencies (p90 + margin)."""
        if not self.recent_latency:
            return 1
        latency = float(np.percentile(self.recent_latency, 90)) * (1 + self.margin)
        return int(min(self.cfg.horizon - 1, max(1, math.ceil(latency / (self.period * 1e3)))))

    def _request(self, obs: dict, delay: int) -> Request:
        """The scheme's request for a chunk from `obs` at this step (eval's `planner_call`). RTC's
        execution horizon is kept within the chunk beyond the frozen delay."""
        execute = max(1, min(self.execute, self.cfg.horizon - delay))
        call = planner_call(self.method, obs, self.queue.pending(self.step, delay), delay, execute)
        return Request(self.step, **call)

    def _receive(self, reply: Reply) -> None:
        self.stats.latencies_ms.append(reply.latency_ms)
        self.recent_latency.append(reply.latency_ms)
        if reply.server_ms is not None:
            self.stats.server_ms.append(reply.server_ms)
        if reply.actions is None:
            self.stats.planner_errors += 1
            return
        request = reply.request
        self.stats.stale_dropped += self.queue.arrive(reply.actions, request.step, request.delay, self.step)
        self.stats.chunks += 1

    def _maybe_request(self, obs: dict) -> None:
        if self.planner.busy:
            return
        delay = self.delay
        if self.queue.due(self.step, delay):
            self.planner.submit(self._request(obs, delay))

    # --- the fast loop ----------------------------------------------------------------------
    def tick(self) -> tuple[dict, np.ndarray]:
        """One control period's work: observe, plan bookkeeping, act. Returns (obs, action sent)."""
        obs = self.inputs.observe(self.robot.observe())
        while (reply := self.planner.poll()) is not None:
            self._receive(reply)
        self._maybe_request(obs)
        planned = self.queue.take(self.step)  # never an action past its step
        hold = np.r_[np.zeros(7), obs["gripper_cmd"]].astype(np.float32)
        if planned is None:
            planned = hold
            if self.stats.chunks == 0:
                self.stats.startup_holds += 1
            else:
                self.stats.underruns += 1
            residual = np.zeros(8, np.float32)
        elif self.refiner is not None:
            start = time.perf_counter()
            residual = np.asarray(self.refiner(obs, planned), np.float32)
            self.stats.refiner_ms.append((time.perf_counter() - start) * 1e3)
        else:
            residual = np.zeros(8, np.float32)
        action = safe_action(planned + residual, obs["qtarget"], self.limits)
        self.last_planned, self.last_residual = planned, residual
        self.robot.act(action)
        self.step += 1
        return obs, action

    def warm_up(self, timeout_s: float = 30.0) -> None:
        """One request answered before the clock starts: first-call costs out of the loop, and a first
        latency measurement for the trigger."""
        self.planner.submit(self._request(self.inputs.observe(self.robot.observe()), 1))
        reply = self.planner.wait(timeout_s)
        if reply is not None and reply.actions is not None:
            self.recent_latency.append(reply.latency_ms)
        self.inputs.reset()

    def run(
        self,
        duration_s: float,
        stop: Callable[[], bool] = lambda: False,
        on_step: Callable[[dict, np.ndarray], None] | None = None,
    ) -> dict[str, Any]:
        """Run the fast loop for `duration_s` (or until `stop()`; Ctrl-C ends it cleanly)."""
        self.robot.start()
        start = last = time.monotonic()
        deadline = start + self.period
        interrupted = False
        try:
            while time.monotonic() - start < duration_s and not stop():
                begin = time.monotonic()
                obs, action = self.tick()
                if on_step is not None:
                    on_step(obs, action)
                done = time.monotonic()
                self.stats.work_ms.append((done - begin) * 1e3)
                if done > deadline:
                    self.stats.missed_deadlines += 1
                    deadline = done + self.period  # re-phase rather than burst to catch up
                else:
                    time.sleep(deadline - done)
                    deadline += self.period
                now = time.monotonic()
                self.stats.periods_s.append(now - last)
                last = now
        except KeyboardInterrupt:
            interrupted = True
        return {
            **self.stats.summary(self.hz),
            "scheme": self.method.scheme,
            "interrupted": interrupted,
            "delay_steps_final": self.delay,
        }
