"""How long the planner's training cache takes to build from a flow dataset (the first minutes of
`train-planner` from nothing): train-planner's way (the columns its variant reads, every core) against
the reference, every column in one process (what it built before it chose columns and workers).

    python benchmarks/cache_build.py FLOW [--variant full] [--workers 2] [--rounds 2]
        [--out benchmarks/results/cache_build.json]

FLOW is an extract-flow folder (benchmarks/planner_recipe.sh's WORK/flow). Each round builds both
caches from nothing in a temporary folder, the reference first and then train-planner's, alternating
the order round by round; the page cache keeps the episodes read once, so the first build of a run is
not counted (a warm-up of the reference), and each starts after a sync. Prints and saves the seconds
of each and their ratio, and checks that the columns both have are equal.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import dsdyn
from dsdyn.configs.train_planner import planner_config
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.planner_data import ARRAYS, COLUMNS, build_cache, cache_columns

RESULTS = Path(__file__).parent / "results"


def timed_build(flow: Path, root: Path, cameras: tuple[str, ...], columns: tuple[str, ...], workers: int):
    shutil.rmtree(root, ignore_errors=True)
    os.sync()  # each build starts with nothing left to write back from the one before
    start = time.perf_counter()
    folder = build_cache((flow,), cameras, root, False, 4.0, columns=columns, workers=workers)
    return time.perf_counter() - start, folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("flow", type=Path)
    parser.add_argument("--variant", default="full")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "cache_build.json")
    args = parser.parse_args()
    model = planner_config("cpu", args.variant, data=(args.flow,)).model
    chosen = cache_columns(model)
    with tempfile.TemporaryDirectory(dir=args.flow.parent) as tmp:
        ref_root, new_root = Path(tmp) / "reference", Path(tmp) / "chosen"
        timed_build(args.flow, ref_root, model.cameras, COLUMNS, 1)  # warm-up: the episodes into memory
        ref, new = [], []
        for r in range(args.rounds):
            order = [("ref", ref_root, COLUMNS, 1), ("new", new_root, chosen, args.workers)]
            for name, root, columns, workers in order if r % 2 == 0 else order[::-1]:
                seconds, folder = timed_build(args.flow, root, model.cameras, columns, workers)
                (ref if name == "ref" else new).append(seconds)
                print(f"round {r}: {name} {seconds:.1f} s ({', '.join(columns)}; {workers} workers)")
        ref_folder, new_folder = next(ref_root.iterdir()), next(new_root.iterdir())
        equal = all(
            np.array_equal(
                np.load(ref_folder / f"{c}.npy", mmap_mode="r"),
                np.load(new_folder / f"{c}.npy", mmap_mode="r"),
            )
            for c in (*ARRAYS, *chosen)
        )
        gb = {
            name: sum(f.stat().st_size for f in folder.glob("*.npy")) / 1e9
            for name, folder in (("reference", ref_folder), ("chosen", new_folder))
        }
        frames = json.loads((new_folder / "meta.json").read_text())["frames"]
    result = {
        "dsdyn": dsdyn.__version__,
        "flow": str(args.flow),
        "frames": frames,
        "variant": args.variant,
        "reference": {
            "columns": list(COLUMNS),
            "workers": 1,
            "seconds": ref,
            "gb": round(gb["reference"], 2),
        },
        "chosen": {
            "columns": list(chosen),
            "workers": args.workers,
            "seconds": new,
            "gb": round(gb["chosen"], 2),
        },
        "speedup": round(min(ref) / min(new), 2),
        "columns_equal": equal,
    }
    print(json.dumps(result, indent=1))
    history = json.loads(args.out.read_text()) if args.out.is_file() else []
    write_json_atomic(args.out, [*history, result])


if __name__ == "__main__":
    main()
