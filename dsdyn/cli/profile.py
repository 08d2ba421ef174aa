"""`dsdyn profile`: per-module latency of the planner, the refiner and the DynBench control step."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.configs.profile import ProfileConfig

D = ProfileConfig()  # every default comes from the config


def profile(
    planner: Path = typer.Option(..., help="Planner checkpoint (train-planner output)."),
    refiner: Path | None = typer.Option(None, help="Refiner checkpoint (train-refiner output)."),
    task: str = typer.Option(D.task, help="DynBench task whose episode the loop runs."),
    device: str = typer.Option(D.device, help="cpu or cuda."),
    iters: int = typer.Option(D.iters, help="Timed control steps."),
    threads: int = typer.Option(D.threads, help="torch and OpenCV threads."),
    out: Path = typer.Option(D.out, help="Output folder."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
) -> None:
    """Time every module of the runtime (median, p90, p99) and derive the latency d and refiner headroom."""
    from dsdyn.stages import profile as stage

    path = stage.run(
        ProfileConfig(
            planner=planner,
            refiner=refiner,
            task=task,
            device=device,
            iters=iters,
            threads=threads,
            out=out,
            overwrite=overwrite,
        )
    )
    typer.echo(f"wrote {path}/profile.json, profile.md, profile.png")


def register(app: typer.Typer) -> None:
    app.command("profile")(profile)
