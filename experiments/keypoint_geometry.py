"""Is the estimator or the image what is off? The moving target located by geometry from the front
keypoint alone, against the estimate head's estimate, on the planner's held-out episodes.

    python experiments/keypoint_geometry.py WORK/planner_base [--frames 3000] [--out FILE.json]

For a planner trained with keypoint supervision (`--keypoint-weight`), the front camera's keypoint of
the moving target (`dsdyn.models.locate.SLOTS`) is turned into a ray through the fixed camera and cut
with the horizontal plane at the target's height: the true height (an oracle: what depth the image
cannot give), and the median height of the task's target over the training frames (no oracle). The
error of each (cm, the target's position; where the target is in view) sits beside the estimator's,
per task, over all in-view frames and within 15 cm of the TCP. If geometry from the keypoint beats the
estimator, the MLP that reads the keypoints is what loses the precision. Also: the estimator's error on
every frame (in view or not; mean and median), and for a planner whose wrist keypoints are supervised,
the same geometry through the wrist camera (placed by forward kinematics of the measured joints).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

import dsdyn
from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.planner_data import planner_training_data
from dsdyn.models.inputs import rgb_input
from dsdyn.models.locate import SLOTS, Camera, camera_poses, keypoint_labels
from dsdyn.models.planner import PROPRIO_DIM
from dsdyn.stages.planner_batches import motion_rows

NEAR = 0.15
KINDS = ("estimator", "oracle", "median", "near", "wrist_oracle", "wrist_median", "wrist_near")


def ray_to_plane(pixels: np.ndarray, height: np.ndarray, size: int, cam: Camera | None = None) -> np.ndarray:
    """(N, 2) pixels of `cam` (default: the fixed front camera; one pose or one per row) and (N,) world
    heights -> (N, 3) world points where the rays meet them (NaN where a ray does not go down to it)."""
    cam = cam or camera_poses("front", np.zeros((1, 7)))
    focal = (size / 2) / math.tan(math.radians(cam.fovy) / 2)
    local = np.stack(
        [(pixels[:, 0] - size / 2) / focal, -(pixels[:, 1] - size / 2) / focal, -np.ones(len(pixels))], -1
    )
    # camera axes -> world
    direction = local @ cam.mat.T if cam.mat.ndim == 2 else np.einsum("bij,bj->bi", cam.mat, local)
    t = (height - cam.pos[..., 2]) / direction[:, 2]
    t = np.where(t > 0, t, np.nan)
    return cam.pos + t[:, None] * direction


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("planner", type=Path)
    parser.add_argument("--frames", type=int, default=3000, help="held-out frames measured (at most)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    model, normalizer = load_planner(args.planner)
    model.eval()
    if not model.cfg.estimates_objects:
        raise SystemExit(f"{args.planner}: not an estimate-head planner trained with --keypoint-weight")
    data, run = planner_training_data(args.planner, model.cfg, objects=True)
    if not run.get("keypoint_weight"):
        raise SystemExit(f"{args.planner}: not an estimate-head planner trained with --keypoint-weight")
    train_eps, val_eps = data.split(run["val_fraction"], run["seed"])
    rng = np.random.default_rng(0)
    val = data.frames_of(np.asarray(val_eps))
    rows = np.sort(rng.choice(val, min(args.frames, len(val)), replace=False))
    size = model.cfg.image_size
    train = data.frames_of(np.asarray(train_eps))
    train = np.sort(rng.choice(train, min(20000, len(train)), replace=False))
    tasks_train = np.array([data.episodes[e]["task"] for e in data.episode[train]])
    objects_train = np.array(data.objects[train])

    def target_world(objects: np.ndarray, tasks: list[str]) -> np.ndarray:
        k = np.array([PROPRIO_DIM + 10 * TASKS[t].tracked.index(TASKS[t].moving) for t in tasks])
        rel = np.take_along_axis(objects, k[:, None] + np.arange(3)[None], 1)
        return rel + objects[:, PROPRIO_DIM - 3 : PROPRIO_DIM]

    median_z = {
        t: float(
            np.median(
                target_world(objects_train[tasks_train == t], [t] * int((tasks_train == t).sum()))[:, 2]
            )
        )
        for t in np.unique(tasks_train)
    }
    per_task: dict[str, dict[str, list]] = {}
    wrist = "wrist" in run.get("keypoint_cameras", ["front"])  # its keypoints are trained onto the bodies
    for i in range(0, len(rows), 256):
        r = rows[i : i + 256]
        objects = np.array(data.objects[r])
        tasks = [data.episodes[e]["task"] for e in data.episode[r]]
        rgb = rgb_input(torch.from_numpy(np.array(data.rgb[r])))
        features = model.encode_images(rgb, motion_rows(data, model.cfg, r, "cpu"))
        est = model.estimate(features, normalizer.objects(torch.from_numpy(objects))[:, :PROPRIO_DIM])
        est = (
            est * torch.from_numpy(normalizer.objects_std) + torch.from_numpy(normalizer.objects_mean)
        ).numpy()
        cameras = ("front", "wrist") if wrist else ("front",)
        labels, seen = keypoint_labels(objects, tasks, size, cameras)
        slot = np.array([SLOTS[t][TASKS[t].tracked.index(TASKS[t].moving)] for t in tasks])
        truth = target_world(objects, tasks)
        heights = np.array([median_z[t] for t in tasks])
        located = {}  # per camera: the keypoint's ray cut at the true height and at the median height
        for c, name in enumerate(cameras):
            pixels = (model.keypoints(features, name).numpy()[np.arange(len(r)), slot] + 1) * size / 2
            pose = camera_poses(name, objects[:, :7].astype(np.float64))
            located[name] = (
                seen[np.arange(len(r)), c, slot],
                ray_to_plane(pixels, truth[:, 2], size, pose),
                ray_to_plane(pixels, heights, size, pose),
            )
        estimated = target_world(est, tasks)
        near = np.linalg.norm(truth - objects[:, PROPRIO_DIM - 3 : PROPRIO_DIM], axis=1) < NEAR
        for j, t in enumerate(tasks):
            acc = per_task.setdefault(t, {k: [] for k in ("all", "all_near", *KINDS)})
            acc["all"].append(np.linalg.norm(estimated[j] - truth[j]))  # every frame, in view or not
            acc["all_near"].append(bool(near[j]))
            if not located["front"][0][j]:
                continue
            _, oracle, median = located["front"]
            acc["estimator"].append(np.linalg.norm(estimated[j] - truth[j]))
            acc["oracle"].append(np.linalg.norm(oracle[j] - truth[j]))
            acc["median"].append(np.linalg.norm(median[j] - truth[j]))
            acc["near"].append(bool(near[j]))
        if wrist:
            in_view, oracle, median = located["wrist"]
            for j, t in enumerate(tasks):
                if in_view[j] and np.isfinite(median[j]).all():
                    acc = per_task[t]
                    acc["wrist_oracle"].append(np.linalg.norm(oracle[j] - truth[j]))
                    acc["wrist_median"].append(np.linalg.norm(median[j] - truth[j]))
                    acc["wrist_near"].append(bool(near[j]))

    def cm(values: list, mask: np.ndarray | None = None, stat=np.mean) -> float | None:
        v = np.asarray(values)
        v = v if mask is None else v[mask]
        return round(float(stat(v) * 100), 2) if len(v) else None

    table = {}
    names = ("all", "estimator", "oracle", "median", "wrist_oracle", "wrist_median")
    for t, acc in per_task.items():
        near = np.asarray(acc["near"])
        table[t] = {"frames": len(acc["all"]), "frames_front_view": len(near), "frames_near": int(near.sum())}
        for name in names:
            mask = {"all": "all_near", "wrist_oracle": "wrist_near", "wrist_median": "wrist_near"}.get(
                name, "near"
            )
            mask = np.asarray(acc[mask], bool)
            table[t][f"{name}_cm"] = cm(acc[name])
            table[t][f"{name}_median_cm"] = cm(acc[name], stat=np.median)
            table[t][f"{name}_near_cm"] = cm(acc[name], mask)
        print(
            f"{t:15s} every frame: estimator {table[t]['all_cm']} cm (median {table[t]['all_median_cm']}) | "
            f"in front view {len(near):5d}: estimator {table[t]['estimator_cm']} "
            f"(near {table[t]['estimator_near_cm']}) | keypoint + true height {table[t]['oracle_cm']} "
            f"(near {table[t]['oracle_near_cm']}) | keypoint + median height {table[t]['median_cm']} "
            f"(near {table[t]['median_near_cm']})"
            + (
                f" | wrist keypoint + median height {table[t]['wrist_median_cm']} "
                f"(near {table[t]['wrist_median_near_cm']})"
                if wrist
                else ""
            )
        )
    summary = {
        name: round(
            float(np.mean([row[f"{name}_cm"] for row in table.values() if row[f"{name}_cm"] is not None])), 2
        )
        for name in names
        if any(row[f"{name}_cm"] is not None for row in table.values())
    }
    print("mean over tasks (cm):", summary)
    result = {
        "planner": str(args.planner),
        "frames": int(len(rows)),
        "near_m": NEAR,
        "median_height_m": median_z,
        "per_task": table,
        "mean_over_tasks_cm": summary,
        "dsdyn_version": dsdyn.__version__,
    }
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
        print(f"saved {args.out}")


if __name__ == "__main__":
    main()
