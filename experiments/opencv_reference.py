"""The bare OpenCV flow calls of extract-flow's default backend (DIS ultrafast, stride 4) in a fresh
process, on recorded frames, at 2 and 1 OpenCV threads: the reference benchmarks/flow_speed.py measures
in a process that has just recorded its dataset, where the same calls run slower.

    python experiments/opencv_reference.py WORK [--threads 2,1]

WORK is a benchmarks/planner_recipe.sh folder (WORK/demos): 15 episodes spread over its tasks, both
cameras. Prints frame pairs a second, the best of three passes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2

from dsdyn.flow import FlowSpec, make_flow
from dsdyn.io.episodes import read_frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--threads", default="2,1")
    args = parser.parse_args()
    files = sorted((args.work / "demos").glob("*/*.mcap"))[::60][:15]
    clips = [read_frames(f, ("front", "wrist")) for f in files]
    grays = [[cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in ep[c]] for ep in clips for c in ("front", "wrist")]
    spec = FlowSpec()
    pairs = sum(len(seq) - spec.stride for seq in grays)
    for n in (int(t) for t in args.threads.split(",")):
        cv2.setNumThreads(n)
        backend = make_flow(spec)
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            for seq in grays:
                for t in range(spec.stride, len(seq)):
                    backend.flow_gray(seq[t - spec.stride], seq[t])
            best = min(best, time.perf_counter() - start)
        print(f"OpenCV threads {n}: {pairs / best:.0f} frame pairs/s", flush=True)


if __name__ == "__main__":
    main()
