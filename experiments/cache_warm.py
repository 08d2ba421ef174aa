"""Random reads from a training cache, cold (its pages dropped from the page cache) against warm
(after `PlannerData.warm`), as the image planner's training reads them: sorted batches of 64 rows of
the rgb and polar arrays.

    python experiments/cache_warm.py CACHE_FOLDER [--batches 8]

Writes experiments/results/cache_warm.json. Drops the folder's pages with posix_fadvise (no root).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from dsdyn.io.planner_data import PlannerData

RESULTS = Path(__file__).parent / "results" / "cache_warm.json"
NAMES = ("rgb", "polar")


def drop(folder: Path) -> None:
    """Ask the kernel to forget the cached pages of the arrays (what a cache larger than memory is)."""
    for name in NAMES:
        fd = os.open(folder / f"{name}.npy", os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def batches_per_s(data: PlannerData, batches: int, seed: int) -> float:
    """Sorted random batches of 64 rows of every array in NAMES, per second."""
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(batches):
        rows = np.sort(rng.choice(len(data.rgb), 64, replace=False))
        for name in NAMES:
            np.array(getattr(data, name)[rows])
    return batches / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("cache", type=Path)
    parser.add_argument("--batches", type=int, default=8)
    args = parser.parse_args()
    data = PlannerData.open(args.cache)
    drop(args.cache)
    cold = batches_per_s(data, args.batches, seed=0)
    drop(args.cache)
    start = time.perf_counter()
    read = data.warm(NAMES)
    warm_s = time.perf_counter() - start
    warm = batches_per_s(data, args.batches, seed=1)  # other rows than the cold pass read
    result = {
        "cache_frames": len(data.rgb),
        "arrays": list(NAMES),
        "gb": read / 1e9,
        "cold_batches_per_s": cold,
        "warm_batches_per_s": warm,
        "speedup": warm / cold,
        "warm_seconds": warm_s,
        "cold_ms_per_row": 1e3 / (64 * cold),
        "note": "batch 64, sorted rows; warm_seconds: reading the arrays through once",
    }
    if not read:
        result["note"] += "; warm skipped: the arrays do not fit in the memory available"
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
