"""What the stages share: a process pool that keeps results identical to one worker, progress bars,
the metrics log of a resumed run."""

from __future__ import annotations

import json
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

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
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if row[key] <= upto:
            rows.append(line)
    Path(path).write_text("".join(r + "\n" for r in rows))
