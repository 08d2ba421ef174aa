"""A process pool whose results do not depend on how many workers it has (the stages' and the
training data's)."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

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
