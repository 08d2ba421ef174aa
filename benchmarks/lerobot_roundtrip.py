"""A dsdyn export read by the real LeRobot: `dsdyn export lerobot`, then lerobot's own LeRobotDataset
(in its side environment, scripts/lerobot_env.sh) loads the folder, and what it gives for a sample of
frames is checked against the MCAP episodes: states and actions exact, images within the codec's error,
episode and frame indices, timestamps and tasks equal.

    python benchmarks/lerobot_roundtrip.py [DATASET=data/quickstart/demos] [--side .lerobot-env/bin/python]
        [--samples 400] [--out benchmarks/results/lerobot_roundtrip.json]

(make quickstart, or `dsdyn generate-demos`, makes DATASET.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from dsdyn.configs.export import ExportLerobotConfig
from dsdyn.io.episodes import iter_episodes
from dsdyn.stages import export

HERE = Path(__file__).parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, nargs="?", default=Path("data/quickstart/demos"))
    parser.add_argument("--side", type=Path, default=Path(".lerobot-env/bin/python"))
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "lerobot_roundtrip.json")
    args = parser.parse_args()
    if not args.side.exists():
        raise SystemExit(f"{args.side}: no LeRobot environment; make it with scripts/lerobot_env.sh")

    episodes = list(iter_episodes(args.dataset))
    starts = np.cumsum([0] + [len(e) for e in episodes])
    rng = np.random.default_rng(0)
    indices = np.sort(rng.choice(starts[-1], min(args.samples, starts[-1]), replace=False))
    indices = np.unique(np.r_[indices, starts[:-1], starts[1:] - 1])  # every episode's first and last frame
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        folder = export.run(ExportLerobotConfig(dataset=args.dataset, out=Path(tmp) / "export"))
        export_s = time.perf_counter() - t0
        npz = Path(tmp) / "lerobot.npz"
        t0 = time.perf_counter()
        subprocess.run(
            [str(args.side), str(HERE / "lerobot_side.py"), str(folder), str(npz), *map(str, indices)],
            check=True,
            env={"HF_HUB_OFFLINE": "1", "PATH": "/usr/bin:/bin"},
        )
        side_s = time.perf_counter() - t0
        got = dict(np.load(npz))
    meta = json.loads(str(got.pop("meta")))
    episode = np.searchsorted(starts, indices, side="right") - 1
    frame = indices - starts[episode]
    state = np.stack(
        [
            np.r_[episodes[e].state["qtarget"][t], episodes[e].state["gripper_cmd"][t]]
            for e, t in zip(episode, frame)
        ]
    )
    action = np.stack([episodes[e].actions[t] for e, t in zip(episode, frame)])
    images = {}
    for key in meta["cameras"]:
        camera = key.rsplit(".", 1)[1]
        truth = np.stack([episodes[e].images[camera][t] for e, t in zip(episode, frame)]).astype(int)
        err = np.abs(got[key].astype(int) - truth)
        images[key] = {"mean_abs_error": float(err.mean()), "p99_abs_error": float(np.quantile(err, 0.99))}
    result = {
        "dataset": str(args.dataset),
        "lerobot": meta["lerobot"],
        "episodes": [meta["episodes"], len(episodes)],
        "frames": [meta["frames"], int(starts[-1])],
        "fps": meta["fps"],
        "frames_checked": len(indices),
        "index_equal": bool(np.array_equal(got["index"], indices)),
        "episode_and_frame_equal": bool(
            np.array_equal(got["episode_index"], episode) and np.array_equal(got["frame_index"], frame)
        ),
        "timestamps_equal": bool(np.allclose(got["timestamp"], frame / meta["fps"], atol=1e-4)),
        "tasks_equal": meta["tasks"] == [episodes[e].instruction for e in episode],
        "state_exact": bool(np.array_equal(got["state"], state.astype(np.float32))),
        "action_exact": bool(np.array_equal(got["action"], action.astype(np.float32))),
        "images": images,
        "export_s": round(export_s, 1),
        "lerobot_load_s": round(side_s, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    checks = (
        "index_equal",
        "episode_and_frame_equal",
        "timestamps_equal",
        "tasks_equal",
        "state_exact",
        "action_exact",
    )
    failed = [k for k in checks if not result[k]] + [k for k, v in images.items() if v["mean_abs_error"] > 6]
    if failed or result["frames"][0] != result["frames"][1]:
        raise SystemExit(f"round trip failed: {failed or 'frame counts'}")


if __name__ == "__main__":
    main()
