"""deploy: the dual-stream runtime in wall-clock time against a robot, and the planner server.

`run` drives a robot (the real-time DynBench robot here) with the fast loop of
`dsdyn.runtime.realtime`, the planner in-process on its own thread or remote over websockets, and
optionally the refiner; it can record the run as a dsdyn episode (MCAP) and for Rerun, and returns
the summary (loop rate, jitter, missed deadlines, planner latency, underruns, success). `serve`
serves a planner checkpoint until interrupted.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np
import torch

import dsdyn
from dsdyn.configs.deploy import DeployConfig, ServeConfig
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.checkpoints import load_planner, load_refiner
from dsdyn.io.episodes import EpisodeWriter
from dsdyn.io.rerun_log import RerunRecorder
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
from dsdyn.registry import lookup
from dsdyn.runtime.methods import METHODS, Method
from dsdyn.runtime.planners import AsyncPlanner, LocalPlanner, OpenpiPolicy, RemotePlanner, served_by_openpi
from dsdyn.runtime.realtime import DualStreamController
from dsdyn.runtime.robot import SimRobot
from dsdyn.runtime.server import PlannerServer
from dsdyn.stages.common import print_table

log = logging.getLogger(__name__)
ROBOTS = {"sim": "DynBench in wall-clock time (MuJoCo)"}


def make_planner(cfg: DeployConfig, method: Method) -> AsyncPlanner:
    """The slow stream: a client of a policy served by openpi for openpi:// addresses, of a dsdyn
    planner server for ws:// ones, else a checkpoint run in-process."""
    if served_by_openpi(cfg.planner):
        return LocalPlanner(OpenpiPolicy(cfg.planner, method))
    if cfg.planner.startswith(("ws://", "wss://")):
        return RemotePlanner(cfg.planner)
    model, normalizer = load_planner(Path(cfg.planner), cfg.device)
    return LocalPlanner(PlannerPolicy(model, normalizer, device=cfg.device, seed=cfg.seed))


def _refiner(cfg: DeployConfig) -> RefinerPolicy | None:
    """The fast stream's refiner, if any; one on estimates gets its own copy of the planner's perception
    (run on the control thread at every step, beside the planner's thread)."""
    if not cfg.refiner:
        return None
    model = load_refiner(cfg.refiner, cfg.device)[0]
    if model.cfg.inputs != "estimate":
        return RefinerPolicy(model, cfg.device)
    if served_by_openpi(cfg.planner) or cfg.planner.startswith(("ws://", "wss://")):
        raise DsdynError(
            f"{cfg.refiner} reads the planner's perception at every step: give --planner the checkpoint "
            "folder it was trained on, not a server"
        )
    perception = PlannerPolicy(*load_planner(Path(cfg.planner), cfg.device), device=cfg.device)
    return RefinerPolicy(model, cfg.device, perception=perception.estimate_objects)


def run(cfg: DeployConfig) -> dict[str, Any]:
    """One real-time run; returns its summary (also printed, and written to `cfg.summary`)."""
    lookup(ROBOTS, cfg.robot, "robot")
    if cfg.hz <= 0 or cfg.duration_s <= 0 or cfg.execute < 1:
        raise DsdynError("--hz and --duration must be positive and --execute at least 1")
    method = lookup(METHODS, cfg.method, "method")
    if method.scheme is None:
        raise DsdynError("deploy runs a planner method, not the expert")
    tasks = resolve_tasks(cfg.task)
    if len(tasks) != 1:
        raise DsdynError("deploy runs one task at a time; give one --task")
    task = tasks[0]
    torch.set_num_threads(1)  # batch-1 work on both streams; more threads stall each other on 2 cores
    refiner = _refiner(cfg)
    planner = make_planner(cfg, method)
    if not planner.cfg.serves(method.variant):
        planner.close()
        raise DsdynError(f"method {cfg.method} runs a {method.variant} planner, not {planner.cfg.variant}")
    robot = SimRobot(task, seed=cfg.seed, image_size=planner.cfg.image_size, hz=cfg.hz)
    controller = DualStreamController(robot, planner, method, refiner, cfg.hz, cfg.execute)
    writer = _episode_writer(cfg, robot) if cfg.record else None
    rerun = RerunRecorder(cfg.record_rerun, "dsdyn-deploy") if cfg.record_rerun else None

    def on_step(obs: dict, action: np.ndarray) -> None:
        if writer is not None:
            writer.add_step(obs, action, bool(robot.info.get("success")), _diagnostics(robot.info))
        if rerun is not None:
            images = {f"camera/{c}": obs[c] for c in robot.env.cameras}
            scalars = {
                "action/joint_delta": action[:7],
                "action/gripper": action[7:],
                "plan/joint_delta": controller.last_planned[:7],
                "action/residual": controller.last_residual,
            }
            rerun.log(controller.step, images, scalars)
            rerun.log_scene(controller.step, robot.env.model, robot.env.sim.data)

    interrupted = []

    def on_sigint(signum, frame) -> None:  # end at a control-step boundary, so the recording stays whole
        interrupted.append(True)

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if main else None
    try:
        controller.warm_up()
        summary = controller.run(
            cfg.duration_s,
            stop=lambda: bool(interrupted) or (cfg.stop_on_done and robot.done),
            on_step=on_step,
        )
        summary["interrupted"] = summary["interrupted"] or bool(interrupted)
    except BaseException:
        if writer is not None:
            writer.abort()  # no half-written episode that looks complete
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        planner.close()
        robot.close()
    summary.update(
        task=task,
        method=cfg.method,
        seed=cfg.seed,
        planner=cfg.planner,
        refiner=str(cfg.refiner) if cfg.refiner else None,
        success=bool(robot.terminated),
        sim_steps=robot.env.steps,
        late_sim_steps=robot.late_steps,
        disconnects=getattr(planner, "disconnects", 0),
    )
    if writer is not None:
        writer.finish(
            {"success": summary["success"], "ended_by": _ended_by(robot, summary), "deploy": summary}
        )
    if rerun is not None:
        rerun.finish(summary["success"])
    if cfg.summary:
        write_json_atomic(cfg.summary, summary)
    _print(summary, cfg)
    return summary


def _ended_by(robot: SimRobot, summary: dict) -> str:
    if summary["interrupted"]:
        return "interrupted"
    return "success" if robot.terminated else "time_limit" if robot.truncated else "duration"


def _episode_writer(cfg: DeployConfig, robot: SimRobot) -> EpisodeWriter:
    env = robot.env
    meta = {**env.episode_meta(cfg.seed), "index": 0, "dsdyn": dsdyn.__version__}
    meta.update(source="deploy", planner=cfg.planner)
    return EpisodeWriter(cfg.record, meta, env.cameras)


def _diagnostics(info: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in info.items() if k not in ("success", "steps")}


def _print(summary: dict[str, Any], cfg: DeployConfig) -> None:
    print_table(
        f"deploy {summary['task']} at {cfg.hz:g} Hz, planner {cfg.planner}",
        ("measure", "value"),
        (
            (key, f"{value:.2f}" if isinstance(value, float) else str(value))
            for key, value in summary.items()
            if key not in ("task", "planner")
        ),
    )


def serve(cfg: ServeConfig) -> None:
    """Serve a planner checkpoint until Ctrl-C."""
    model, normalizer = load_planner(cfg.planner, cfg.device)
    server = PlannerServer(
        PlannerPolicy(model, normalizer, device=cfg.device), cfg.host, cfg.port, cfg.max_message
    )
    if cfg.host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("serving on %s: anyone who can reach this address can use the planner", cfg.host)
    print(
        json.dumps(
            {
                "serving": f"ws://{server.host}:{server.port}",
                "health": f"http://{server.host}:{server.port}/healthz",
            }
        )
    )
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
