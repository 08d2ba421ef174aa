"""`dsdyn export`: datasets for other frameworks (LeRobotDataset v3.0)."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.configs.export import ExportLerobotConfig

D = ExportLerobotConfig()  # every default comes from the config

app = typer.Typer(
    help="Export a dataset for other frameworks: a LeRobotDataset v3.0 folder.",
    no_args_is_help=True,
    add_completion=False,
)


@app.command("lerobot")
def lerobot(
    dataset: Path = typer.Argument(..., help="Dataset from generate-demos (never modified)."),
    out: Path = typer.Argument(..., help="The LeRobotDataset v3.0 folder to write."),
    tasks: str | None = typer.Option(
        None, "--task", "--tasks", help="Comma-separated tasks (default: every task of the dataset)."
    ),
    include_failed: bool = typer.Option(
        False, "--include-failed", help="Also the expert episodes that failed."
    ),
    crf: int = typer.Option(D.crf, help="H.264 quality of the videos (0 lossless .. 51)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
) -> None:
    """A dataset as a LeRobotDataset v3.0 folder: both cameras as videos, state and action, the
    instruction as the task (LeRobot's ACT, Diffusion Policy and SmolVLA train on it)."""
    from dsdyn.stages import export as stage

    cfg = ExportLerobotConfig(
        dataset=dataset,
        out=out,
        tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()) if tasks else None,
        include_failed=include_failed,
        crf=crf,
        overwrite=overwrite,
    )
    path = stage.run(cfg)
    typer.echo(f"wrote {path}  (LeRobotDataset('dsdyn/<name>', root='{path}'); dsdyn info {path})")


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="export")
