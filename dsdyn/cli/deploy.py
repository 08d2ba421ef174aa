"""`dsdyn deploy`: the real-time dual-stream runtime (`run`) and the planner server (`serve-planner`)."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.configs.deploy import DeployConfig, ServeConfig

D, S = DeployConfig(), ServeConfig()  # every default comes from the configs

app = typer.Typer(
    help="Run the dual-stream runtime in wall-clock time; serve a planner over websockets.",
    no_args_is_help=True,
    add_completion=False,
)


@app.command("run")
def run(
    robot: str = typer.Option(D.robot, help="Robot implementation (sim: DynBench in wall-clock time)."),
    task: str = typer.Option(D.task, help="DynBench task of the simulated robot."),
    planner: str = typer.Option(..., help="Planner checkpoint (in-process) or ws://host:port (a server)."),
    refiner: Path | None = typer.Option(None, help="Refiner checkpoint (from train-refiner)."),
    method: str = typer.Option(D.method, help="Planner handling to follow (dsdyn, dsdyn-no-future, ...)."),
    duration: float = typer.Option(D.duration_s, help="Seconds to run (ends earlier when the task is done)."),
    hz: float = typer.Option(D.hz, help="Rate of the fast loop."),
    execute: int = typer.Option(
        D.execute, help="Execution horizon K: planned actions used per chunk (H is the planner's)."
    ),
    seed: int = typer.Option(D.seed, help="Episode seed of the simulated robot."),
    record: Path | None = typer.Option(None, help="Record the run as an MCAP episode."),
    record_rerun: Path | None = typer.Option(None, help="Record the run as a Rerun .rrd file."),
    summary: Path | None = typer.Option(None, help="Write the summary as JSON here."),
    keep_going: bool = typer.Option(False, "--keep-going", help="Run the whole duration even after success."),
    device: str = typer.Option(D.device, help="Device of in-process models."),
) -> None:
    """Drive a robot with the fast loop, the planner asynchronous (local thread or remote server)."""
    from dsdyn.stages import deploy as stage

    stage.run(
        DeployConfig(
            robot=robot,
            task=task,
            seed=seed,
            planner=planner,
            refiner=refiner,
            method=method,
            duration_s=duration,
            hz=hz,
            execute=execute,
            stop_on_done=not keep_going,
            record=record,
            record_rerun=record_rerun,
            summary=summary,
            device=device,
        )
    )


@app.command("serve-planner")
def serve_planner(
    planner: Path = typer.Option(..., help="Planner checkpoint (train-planner output)."),
    host: str = typer.Option(S.host, help="Address to listen on (loopback unless told otherwise)."),
    port: int = typer.Option(S.port, help="Port (0 picks a free one)."),
    device: str = typer.Option(S.device, help="cpu or cuda."),
) -> None:
    """Serve the planner's infer over websockets (msgpack numpy arrays; GET /healthz)."""
    from dsdyn.stages import deploy as stage

    stage.serve(ServeConfig(planner=planner, host=host, port=port, device=device))


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="deploy")
