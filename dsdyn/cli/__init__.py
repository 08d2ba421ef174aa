"""The `dsdyn` command line: one small module per command."""

from __future__ import annotations

import logging
import sys

import typer

from dsdyn.cli import (
    deploy,
    evaluate,
    extract_flow,
    generate_demos,
    info,
    profile,
    train_planner,
    train_refiner,
)
from dsdyn.errors import DsdynError

app = typer.Typer(
    help="dsdyn: manipulation of moving objects (DSDyn-VLA, DynBench). Each command is a file-to-file step.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
generate_demos.register(app)
extract_flow.register(app)
train_planner.register(app)
train_refiner.register(app)
evaluate.register(app)
deploy.register(app)
profile.register(app)
info.register(app)


def main() -> None:
    """Entry point: run the app, printing user-facing errors as one line."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        app()
    except DsdynError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
