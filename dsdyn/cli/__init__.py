"""The `dsdyn` command line: one small module per command, imported only when its command runs.

`dsdyn --help` lists the commands from `COMMANDS` without importing them (their modules pull in
torch and MuJoCo, seconds on a small machine); `dsdyn <command> ...` imports that command's module
alone. `app` (the whole Typer app, every command registered) is built on first use, for tests and
for embedding.
"""

from __future__ import annotations

import importlib
import logging
import sys
from typing import Any

import typer
from typer import _click
from typer.core import TyperCommand, TyperGroup

from dsdyn.errors import DsdynError

HELP = "dsdyn: manipulation of moving objects (DSDyn-VLA, DynBench). Each command is a file-to-file step."
COMMANDS = {
    "generate-demos": ("generate_demos", "Record scripted-expert episodes of DynBench tasks as MCAP files."),
    "extract-flow": (
        "extract_flow",
        "Compute dense optical flow for every episode of a dataset (inputs are never modified).",
    ),
    "train-planner": (
        "train_planner",
        "Train a Flow-Planner on every task in the data (instruction-conditioned).",
    ),
    "train-refiner": (
        "train_refiner",
        "Train a Res-Refiner: a bounded residual on every planned action, learnt in DynBench.",
    ),
    "eval": ("evaluate", "Evaluate methods on DynBench under simulated latency."),
    "deploy": (
        "deploy",
        "Run the dual-stream runtime in wall-clock time; serve a planner over websockets.",
    ),
    "profile": (
        "profile",
        "Time every module of the runtime (median, p90, p99) and derive the latency d and refiner headroom.",
    ),
    "export": ("export", "Export a dataset for other frameworks: a LeRobotDataset v3.0 folder."),
    "info": ("info", "Print tasks, episodes, lengths, success and channels of a dataset or an episode."),
}
"""Command -> (its module under dsdyn.cli, the one-line help `dsdyn --help` shows)."""


def _register(root: typer.Typer, name: str) -> None:
    importlib.import_module(f"dsdyn.cli.{COMMANDS[name][0]}").register(root)


def load_command(name: str) -> _click.Command:
    """The real command `name`, its module imported."""
    root = typer.Typer()
    _register(root, name)
    return typer.main.get_group(root).commands[name]


class LazyCommands(TyperGroup):
    """The top-level group: each command a placeholder with its one-line help until it is invoked."""

    def __init__(self) -> None:
        stubs = {name: TyperCommand(name=name, help=text) for name, (_, text) in COMMANDS.items()}
        super().__init__(name="dsdyn", commands=stubs, help=HELP, no_args_is_help=True)
        self.loaded: set[str] = set()

    def resolve_command(self, ctx: _click.Context, args: list[str]):
        name = args[0] if args else None
        if name in COMMANDS and name not in self.loaded:
            self.commands[name] = load_command(name)
            self.loaded.add(name)
        return super().resolve_command(ctx, args)


def _app() -> typer.Typer:
    app = typer.Typer(help=HELP, no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
    for name in COMMANDS:
        _register(app, name)
    return app


def __getattr__(name: str) -> Any:
    if name == "app":
        globals()["app"] = _app()
        return globals()["app"]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main(args: list[str] | None = None) -> None:
    """Entry point: run the command line, printing user-facing errors as one line."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's INFO line on every import
    try:
        LazyCommands().main(args, prog_name="dsdyn")
    except DsdynError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
