"""What the stages share: progress bars, the metrics log of a resumed run, the summary table a stage
prints when it ends (their process pool is `dsdyn.parallel`)."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from dsdyn.io.plots import read_log

R = TypeVar("R")


def progress() -> Progress:
    """A progress bar with count and time left, kept on screen when done."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        transient=False,
    )


def track(items: Iterable[R], total: int, done: int, description: str) -> Iterator[R]:
    """Iterate `items` under a progress bar that starts at `done` of `total`."""
    with progress() as bar:
        task = bar.add_task(description, total=total, completed=done)
        for item in items:
            yield item
            bar.advance(task)


def truncate_log(path: Path, key: str, upto: int) -> None:
    """Keep the lines of a JSON-lines log whose `key` is at most `upto` (what a resumed run starts
    from); a line torn by a kill (not valid JSON) is dropped, not an error."""
    if not Path(path).exists():
        return
    rows = [row for row in read_log(path) if row[key] <= upto]
    Path(path).write_text("".join(json.dumps(r) + "\n" for r in rows))


def by_task(entries: Iterable[dict]) -> dict[str, list[dict]]:
    """Manifest entries (each with a "task") grouped by task, tasks in the order they first appear."""
    groups: dict[str, list[dict]] = {}
    for e in entries:
        groups.setdefault(e["task"], []).append(e)
    return groups


def print_table(title: str, columns: Iterable[str], rows: Iterable[Iterable[str]], *after: str) -> None:
    """A stage's closing summary: a table (first column left-aligned, the numbers right), then lines."""
    table = Table(title=title)
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    console = Console()
    console.print(table)
    for line in after:
        console.print(line)
