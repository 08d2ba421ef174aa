"""What the stages share: a process pool that keeps results identical to one worker, progress bars,
the metrics log of a resumed run, the summary table a stage prints when it ends."""

from __future__ import annotations

import json
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from dsdyn.io.plots import read_log

T = TypeVar("T")
R = TypeVar("R")


def parallel_map(fn: Callable[[T], R], items: list[T], workers: int, threads: int = 1) -> Iterator[R]:
    """fn over items in `workers` processes (in completion order; callers key results themselves).

    spawn, not fork: each worker opens its own MuJoCo, OpenGL and OpenCV state. With one worker,
    `threads` > 1 overlaps work that releases the GIL (OpenCV, image codecs, compression).
    """
    if workers <= 1 and threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(threads) as pool:
            yield from pool.map(fn, items)
        return
    if workers <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    with mp.get_context("spawn").Pool(min(workers, len(items))) as pool:
        yield from pool.imap_unordered(fn, items)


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
