"""`--config FILE` and `--print-config`, the same on every command that runs a stage from a config.

`--config` reads every setting from a run's config.json (or `--print-config`'s output): what the run
makes comes from the file, and beside it the command line may give only the options that change how
a run goes, not what it makes (the stage's RUN_OPTIONS: --out, --workers, --device, ...); --overwrite
and --resume are this invocation's, never the file's. `--print-config` prints the settings a command
would run with, from its options or its --config, and stops.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import typer
from typer._click.core import ParameterSource

from dsdyn.errors import DsdynError

T = TypeVar("T")

CONFIG_HELP = (
    "Read every setting from this JSON (a run's config.json, or its folder, or --print-config's output); "
    "beside it only --out, --overwrite, --resume, the other options of how a run goes, and --set."
)
PRINT_HELP = "Print the settings (from the options or --config) as JSON and stop."
SET_HELP = (
    "FIELD=VALUE: set a field the options do not cover (e.g. degrade_cover=0.5, model.keypoint_spread=true; "
    "--print-config lists them); repeatable, after the options and --config."
)


def config_option() -> Any:
    return typer.Option(None, "--config", help=CONFIG_HELP)


def print_option() -> Any:
    return typer.Option(False, "--print-config", help=PRINT_HELP)


def set_option() -> Any:
    return typer.Option([], "--set", help=SET_HELP)


def resolve(
    ctx: typer.Context,
    kind: type[T],
    config: Path | None,
    run_options: tuple[str, ...],
    build: Callable[[], T],
    check: Callable[[T], T] | None = None,
) -> T:
    """The command's config: `build()` from its options, or with --config the file's with the
    RUN_OPTIONS given on the command line (any other option beside --config is a DsdynError), then each
    --set field; a config read or set is passed through `check` (what `build` checks of those it makes)."""
    from dsdyn.configs.files import read_config, with_settings

    sets = list(ctx.params.get("set_") or ())
    if config is None:
        cfg = build()
    else:
        given = [
            name
            for name in ctx.params
            if name not in ("config", "print_config", "set_")
            and ctx.get_parameter_source(name) is ParameterSource.COMMANDLINE
        ]
        settings = [n for n in given if n not in run_options]
        if settings:
            flags = ", ".join("--" + n.replace("_", "-") for n in settings)
            raise DsdynError(f"--config {config} holds every setting: drop {flags}, or change it in the file")
        runs = {n: ctx.params[n] for n in given if n in run_options}
        cfg = replace(read_config(kind, config), **{"overwrite": False, "resume": False, **runs})
    if sets:
        cfg = with_settings(kind, cfg, sets)
    return check(cfg) if check and (config is not None or sets) else cfg


def printed(cfg: Any, print_config: bool) -> bool:
    """With --print-config, print `cfg` (the JSON that --config reads back) and say so: the command
    then stops."""
    if print_config:
        from dsdyn.io.artifacts import config_dict

        typer.echo(json.dumps(config_dict(cfg), indent=2))
    return print_config
