"""Save a contact sheet of every DynBench task as the policies see it (both cameras, 64x64).

    python scripts/dynbench_gallery.py [--out artifacts/gallery.png] [--image-size 64] [--seed 0]

Rows are tasks; columns are the front and wrist views at a few moments of an expert episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS


def task_row(name: str, image_size: int, seed: int, moments=(0, 10, 20, 30)) -> np.ndarray:
    env = DynBenchEnv(name, image_size=image_size)
    obs, _ = env.reset(seed=seed)
    expert = env.expert()
    tiles = []
    for step in range(max(moments) + 1):
        if step in moments:
            tiles += [obs["front"], obs["wrist"]]
        obs, _, terminated, truncated, _ = env.step(env.expert_action(expert))
        if terminated or truncated:
            obs, _ = env.reset(seed=seed)
    env.close()
    row = np.concatenate(tiles, axis=1)
    label = np.full((image_size, 150, 3), 255, np.uint8)
    cv2.putText(label, name, (4, image_size // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return np.concatenate([label, cv2.resize(row, None, fx=1, fy=1)], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("artifacts/gallery.png"))
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sheet = np.concatenate([task_row(name, args.image_size, args.seed) for name in TASKS], axis=0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(
        str(args.out), cv2.resize(sheet, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)[..., ::-1]
    )
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
