"""`dsdyn extract-flow`: optical flow for a demonstration dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.cli.settings import config_option, print_option, printed, resolve, set_option
from dsdyn.configs.extract_flow import RUN_OPTIONS, ExtractFlowConfig
from dsdyn.errors import DsdynError
from dsdyn.flow.backends import FlowSpec

D = ExtractFlowConfig()  # every default comes from the config


def extract_flow(
    ctx: typer.Context,
    input: Path = typer.Option(D.input, "--data", "--in", help="Dataset from generate-demos."),
    out: Path = typer.Option(D.out, help="Flow dataset to write."),
    method: str = typer.Option(FlowSpec.method, help="dis or farneback."),
    quality: str = typer.Option(FlowSpec.quality, help="DIS preset: ultrafast (default), fast, medium."),
    cameras: str = typer.Option(",".join(D.cameras), help="Comma-separated cameras."),
    stride: int = typer.Option(FlowSpec.stride, help="Flow between frames t - stride and t."),
    max_speed: float = typer.Option(
        FlowSpec.max_speed, help="Flow (px per stride) at full polar brightness."
    ),
    previews: str = typer.Option(
        str(D.previews),
        help="Episodes of each task that also carry the polar flow as images for Foxglove, or 'all'.",
    ),
    workers: int = typer.Option(D.workers, help="Worker processes (results do not depend on it)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(False, "--resume", help="Keep complete flow episodes, redo the rest."),
    config: Path | None = config_option(),
    print_config: bool = print_option(),
    set_: list[str] = set_option(),
) -> None:
    """Compute dense optical flow for every episode of a dataset (inputs are never modified)."""
    from dsdyn.stages import extract_flow as stage

    cfg = resolve(
        ctx,
        ExtractFlowConfig,
        config,
        RUN_OPTIONS,
        lambda: ExtractFlowConfig(
            input=input,
            out=out,
            flow=FlowSpec(method, quality, stride, max_speed),
            cameras=tuple(c.strip() for c in cameras.split(",") if c.strip()),
            previews=preview_count(previews),
            workers=workers,
            overwrite=overwrite,
            resume=resume,
        ),
    )
    if printed(cfg, print_config):
        return
    path = stage.run(cfg)
    shown = {None: "every episode", 0: ""}.get(cfg.previews, f"the first {cfg.previews} of each task")
    view = f"; view /flow/<camera>/preview in Foxglove ({shown})" if shown else ""
    typer.echo(f"wrote {path}  (inspect: dsdyn info {path}{view})")


def preview_count(text: str) -> int | None:
    """--previews: a whole number of episodes a task, 0 or more, or 'all' (None)."""
    if text.strip().lower() == "all":
        return None
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise DsdynError(f"--previews takes a number of episodes a task (0 or more) or 'all', not {text!r}")
    return count


def register(app: typer.Typer) -> None:
    app.command("extract-flow")(extract_flow)
