"""`dsdyn eval`: evaluate a method over tasks and delays; `dsdyn eval report` combines runs."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from dsdyn.cli.settings import config_option, print_option, printed, resolve, set_option
from dsdyn.configs.evaluate import RUN_OPTIONS, EvalConfig
from dsdyn.errors import DsdynError

D = EvalConfig()  # every default comes from the config

app = typer.Typer(
    help="Evaluate methods on DynBench under simulated latency.", no_args_is_help=True, add_completion=False
)


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))  # an empty item ("0,,2") is an error too
    except ValueError as exc:
        raise DsdynError(f"--delay takes comma-separated integers, not {text!r}") from exc


@app.callback(invoke_without_command=True)
def evaluate(
    ctx: typer.Context,
    method: str = typer.Option(D.method, help="Method name (see --list-methods)."),
    scheme: str | None = typer.Option(
        D.scheme,
        help="Execute the method's planner under this scheme instead (sync, naive, streaming, rtc, "
        "future): recorded as METHOD@SCHEME.",
    ),
    planner: str | None = typer.Option(
        None,
        help="Planner run folder (from train-planner), or openpi://host:port (a policy served by openpi).",
    ),
    refiner: Path | None = typer.Option(
        None,
        help="Refiner run folder (from train-refiner), for a method with a refiner (dsdyn, dsdyn-rl, ...).",
    ),
    tasks: str = typer.Option(
        ",".join(D.tasks),
        "--task",
        "--tasks",
        help="'all' or comma-separated task names (--tasks: the same).",
    ),
    episodes: int = typer.Option(D.episodes, help="Trials per task and delay."),
    delay: str = typer.Option(
        ",".join(map(str, D.delays)), help="Comma-separated inference delays (control steps)."
    ),
    execute: int = typer.Option(
        D.execute, help="Execution horizon K: actions used per chunk (0: max(delay, 1))."
    ),
    speed_scale: float = typer.Option(D.speed_scale, help="Every object speed times this (difficulty axis)."),
    seed: int = typer.Option(D.seed, help="Episode i uses the split's seed i + seed."),
    split: str = typer.Option(
        D.split, help="dev (choose recipes and options on it) or test (report on it: seeds never chosen on)."
    ),
    workers: int = typer.Option(D.workers, help="Worker processes (results do not depend on it)."),
    lockstep: int = typer.Option(
        D.lockstep,
        help="Episodes of a task and delay a worker steps side by side, the planner's perception read in "
        "one batch (1: one at a time; results differ by float rounding).",
    ),
    out: Path = typer.Option(D.out, help="Output folder."),
    perturb: str | None = typer.Option(
        None,
        help="occlusion=0.2, disc-occlusion=0.2, target-occlusion=0.5, low-light, high-light, noise, blink "
        "(NAME@CAMERA: that camera only); state: object-noise=0.02, object-bias (m).",
    ),
    auto_exposure: bool = typer.Option(
        D.auto_exposure,
        "--auto-exposure",
        help="Scale the camera frames back to the light of the planner's training images where it changed.",
    ),
    hold_dark_frames: bool = typer.Option(
        D.hold_dark_frames,
        "--hold-dark-frames",
        help="Stand a camera's last good frame in for a much darker one (a blink).",
    ),
    record_rerun: int = typer.Option(D.record_rerun, help="Save this many episodes as Rerun .rrd files."),
    video: int = typer.Option(
        D.video, help="Write mp4s of this many episodes per task (OUT/videos; cameras and flow side by side)."
    ),
    device: str = typer.Option(D.device, help="Planner device."),
    list_methods: bool = typer.Option(False, "--list-methods", help="Print the methods and exit."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    resume: bool = typer.Option(False, "--resume", help="Continue a killed run."),
    config: Path | None = config_option(),
    print_config: bool = print_option(),
    set_: list[str] = set_option(),
) -> None:
    """Run one method on DynBench tasks over a sweep of inference delays."""
    if ctx.invoked_subcommand is not None:
        return
    from dsdyn.runtime.methods import METHODS

    if list_methods:
        for name, m in METHODS.items():
            planner_note = f"planner variant {m.variant}" if m.variant else "no planner"
            if m.refiners:
                planner_note += f", {' or '.join(m.refiners)} refiner"
            typer.echo(f"{name:18s} {m.description} [{planner_note}]")
        return
    from dsdyn.stages import evaluate as stage

    cfg = resolve(
        ctx,
        EvalConfig,
        config,
        RUN_OPTIONS,
        lambda: EvalConfig(
            method=method,
            scheme=scheme,
            planner=planner,
            refiner=refiner,
            tasks=tuple(tasks.split(",")),
            episodes=episodes,
            delays=_ints(delay),
            execute=execute,
            speed_scale=speed_scale,
            seed=seed,
            split=split,
            perturb=perturb,
            record_rerun=record_rerun,
            video=video,
            auto_exposure=auto_exposure,
            hold_dark_frames=hold_dark_frames,
            out=out,
            workers=workers,
            lockstep=lockstep,
            device=device,
            overwrite=overwrite,
            resume=resume,
        ),
    )
    if printed(cfg, print_config):
        return
    path = stage.run(cfg)
    typer.echo(f"wrote {path}/results.json, report.md, success_vs_delay.png, success_per_task.png")


@app.command("report")
def report(
    runs: list[Path] = typer.Argument(..., help="Eval output folders to combine."),
    out: Path = typer.Option(Path("artifacts/eval/report"), help="Where the combined report goes."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing report folder."),
) -> None:
    """Combine several eval runs into one report (methods as rows)."""
    from dsdyn.io.artifacts import CONFIG, OutputExists, sha256_file, write_json_atomic, write_manifest
    from dsdyn.io.checkpoints import atomic_dir
    from dsdyn.io.reports import write_report

    results = []
    for run in runs:
        path = run / "results.json"
        if not path.is_file():
            raise DsdynError(f"{run}: no results.json (not an eval run, or it did not finish)")
        results.append(json.loads(path.read_text()))
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise OutputExists(f"{out} already exists; pass --overwrite to replace the report there")
    settings = {"runs": [str(r) for r in runs]}
    with atomic_dir(out) as tmp:  # the old report stays whole until the new one is
        write_report(results, tmp)
        write_json_atomic(tmp / CONFIG, settings)
        inputs = {str(r): sha256_file(r / "results.json") for r in runs}
        write_manifest(tmp, "dsdyn.eval-report/1", "eval report", settings, None, inputs=inputs)
    typer.echo(f"wrote {out}/report.md and plots")


@app.command("compare")
def compare(
    new: Path = typer.Argument(..., help="An eval output folder (or its results.json)."),
    old: Path = typer.Argument(..., help="Another, on the same seeds, to pair it with."),
    out: Path | None = typer.Option(None, help="Also write the numbers here as JSON."),
    md: Path | None = typer.Option(None, help="Also write the table here as Markdown."),
) -> None:
    """Pair two evaluations of the same seeds: success and first stage per task, paired differences."""
    from dsdyn.io.artifacts import atomic_path, write_json_atomic
    from dsdyn.io.reports import compare as pair
    from dsdyn.io.reports import comparison_table

    rows = []
    for path in (new, old):
        file = path / "results.json" if path.is_dir() else path
        if not file.is_file():
            raise DsdynError(f"{path} holds no results.json: pass a `dsdyn eval` output folder")
        rows.append(json.loads(file.read_text())["episodes"])
    result = {**pair(*rows), "inputs": {"new": str(new), "old": str(old)}}
    text = comparison_table(result, (new.name, old.name))
    typer.echo(text)
    if out:
        write_json_atomic(out, result)
        typer.echo(f"wrote {out}")
    if md:
        with atomic_path(md) as tmp:
            tmp.write_text(text + "\n")
        typer.echo(f"wrote {md}")


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="eval")
