"""Commands of the design whose issues have not landed yet: they say so and exit with code 2."""

from __future__ import annotations

import sys

import typer

PENDING = {
    "profile": "Time each module of the planner and refiner.",
    "deploy": "Run the dual-stream runtime in wall-clock time, with a remote planner.",
}


def _pending(name: str, help_text: str):
    def command(ctx: typer.Context) -> None:
        print(
            f"error: `dsdyn {name}` is not implemented yet (see the project's open issues)", file=sys.stderr
        )
        raise typer.Exit(2)

    command.__doc__ = f"{help_text} [not implemented yet]"
    return command


def register(app: typer.Typer) -> None:
    for name, help_text in PENDING.items():
        app.command(name, context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(
            _pending(name, help_text)
        )
