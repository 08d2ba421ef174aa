"""Run inside the LeRobot side environment (scripts/lerobot_env.sh), by benchmarks/lerobot_roundtrip.py:
load a dsdyn export with lerobot's own LeRobotDataset and save what it gives for some frames.

    .lerobot-env/bin/python benchmarks/lerobot_side.py EXPORT OUT.npz INDEX [INDEX ...]
"""

import json
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main() -> None:
    root, out, indices = sys.argv[1], sys.argv[2], [int(i) for i in sys.argv[3:]]
    ds = LeRobotDataset("dsdyn/export", root=root)
    cameras = [k for k in ds.meta.video_keys]
    items = [ds[i] for i in indices]
    arrays = {
        "index": np.array([int(x["index"]) for x in items]),
        "episode_index": np.array([int(x["episode_index"]) for x in items]),
        "frame_index": np.array([int(x["frame_index"]) for x in items]),
        "timestamp": np.array([float(x["timestamp"]) for x in items]),
        "state": np.stack([x["observation.state"].numpy() for x in items]),
        "action": np.stack([x["action"].numpy() for x in items]),
    }
    for key in cameras:  # float CHW in [0, 1] -> uint8 HWC, as recorded
        chw = np.stack([x[key].numpy() for x in items])
        arrays[key] = np.round(np.moveaxis(chw, 1, -1) * 255).astype(np.uint8)
    import lerobot

    meta = {
        "lerobot": lerobot.__version__,
        "frames": len(ds),
        "episodes": ds.num_episodes,
        "fps": ds.fps,
        "cameras": cameras,
        "tasks": [x["task"] for x in items],
    }
    np.savez(out, meta=json.dumps(meta), **arrays)


if __name__ == "__main__":
    main()
