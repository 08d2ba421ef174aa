"""`dsdyn generate-demos`: record scripted-expert demonstrations."""

from __future__ import annotations

from pathlib import Path

import typer

from dsdyn.cli.settings import config_option, print_option, printed, resolve, set_option
from dsdyn.configs.generate_demos import DEMO_PRESETS, RUN_OPTIONS, GenerateDemosConfig, with_overrides
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.registry import lookup

D = GenerateDemosConfig()  # every default comes from the config (the preset fills the None ones)


def generate_demos(
    ctx: typer.Context,
    task: str = typer.Option(
        ",".join(D.tasks), "--task", "--tasks", help="Task name, comma-separated names, or 'all'."
    ),
    episodes: int | None = typer.Option(None, help="Episodes per task (default: the preset's)."),
    out: Path = typer.Option(D.out, help="Dataset folder to write."),
    seed: int = typer.Option(D.seed, help="Episode i uses seed + i."),
    workers: int = typer.Option(D.workers, help="Worker processes (results do not depend on it)."),
    image_size: int | None = typer.Option(None, help="Camera resolution in pixels (square)."),
    cameras: str = typer.Option(
        ",".join(D.cameras),
        help="Cameras to record, comma-separated, or 'none' (state only: for --inputs state).",
    ),
    robot: str = typer.Option(D.robot, help="'panda' (built in) or 'menagerie'."),
    image_format: str = typer.Option(D.image_format, help="png (exact pixels) or jpeg (smaller)."),
    preset: str = typer.Option("cpu", help="Named preset: debug, cpu, paper."),
    action_noise: float | None = typer.Option(
        None,
        help="DART noise on executed joint deltas, a fraction of their bound (default: each task's, "
        "0.6, and 0.3 on the precise placements).",
    ),
    task_noise: str = typer.Option(
        "",
        help="Per-task exceptions to --action-noise, e.g. mobile_pour=0.3,dynamic_stack=0.3.",
    ),
    policy: Path | None = typer.Option(
        None,
        help="DAgger: a planner checkpoint that drives the arm while the expert labels every step.",
    ),
    method: str = typer.Option(D.method, help="With --policy: the method it runs as (default: alone)."),
    execute: int = typer.Option(D.execute, help="With --policy: its execution horizon K."),
    beta: float = typer.Option(D.beta, help="With --policy: the chance the expert acts on a step."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(
        False, "--resume", help="Keep complete episodes already there, redo the rest."
    ),
    config: Path | None = config_option(),
    print_config: bool = print_option(),
    set_: list[str] = set_option(),
) -> None:
    """Record scripted-expert episodes of DynBench tasks as MCAP files."""
    from dsdyn.stages import generate_demos as stage

    cfg = resolve(
        ctx,
        GenerateDemosConfig,
        config,
        RUN_OPTIONS,
        lambda: with_overrides(
            lookup(DEMO_PRESETS, preset, "preset"),
            tasks=tuple(resolve_tasks(task)),
            episodes=episodes,
            out=out,
            seed=seed,
            workers=workers,
            image_size=image_size,
            cameras=_cameras(cameras),
            robot=robot,
            image_format=image_format,
            overwrite=overwrite,
            resume=resume,
            action_noise=action_noise,
            task_noise=_task_noise(task_noise),
            policy=policy,
            method=method,
            execute=execute,
            beta=beta,
        ),
    )
    if printed(cfg, print_config):
        return
    path = stage.run(cfg)
    typer.echo(f"wrote {path}  (inspect: dsdyn info {path}; view: open any .mcap in Foxglove)")


def _task_noise(text: str) -> tuple[tuple[str, float], ...] | None:
    """'task=noise,...' -> pairs (None for an empty option: the preset's)."""
    from dsdyn.errors import DsdynError

    if not text.strip():
        return None
    pairs = []
    for item in text.split(","):
        task, _, value = item.partition("=")
        try:
            pairs.append((task.strip(), float(value)))
        except ValueError:
            raise DsdynError(
                f"--task-noise takes task=noise pairs separated by commas, not {item!r}"
            ) from None
    return tuple(pairs)


def _cameras(text: str) -> tuple[str, ...]:
    from dsdyn.dynbench.env import CAMERAS
    from dsdyn.errors import DsdynError

    if text.strip() == "none":
        return ()
    names = tuple(c.strip() for c in text.split(",") if c.strip())
    unknown = [c for c in names if c not in CAMERAS]
    if unknown or not names:
        raise DsdynError(f"--cameras takes some of {', '.join(CAMERAS)} or 'none', not {text!r}")
    return names


def register(app: typer.Typer) -> None:
    app.command("generate-demos")(generate_demos)
