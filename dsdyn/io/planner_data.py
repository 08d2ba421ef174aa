"""Training data for the planner: flow datasets decoded once into memory-mapped arrays.

Decoding PNGs and reading MCAP every epoch would dominate training on a CPU, so the first run
decodes every frame into .npy files under `cache_dir/<key>/`, where the key hashes the datasets'
manifests (a changed dataset gets a new cache); later runs map them without reading anything else.
The folder appears only when complete (built under a temporary name, then renamed).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dsdyn.dynbench.tasks import TASKS, make_task
from dsdyn.flow.encode import polar_rgb
from dsdyn.io.artifacts import sha256_file
from dsdyn.io.episodes import iter_episodes, read_episode, trainable
from dsdyn.io.flow_episodes import iter_flow_episodes, load_flow_manifest
from dsdyn.models.inputs import OBJECT_DIM, object_features
from dsdyn.models.tokenizer import tokenize

CACHE_VERSION = 2
ARRAYS = ("rgb", "flow", "polar", "state", "action", "episode", "step")


def state_vector(qtarget: np.ndarray, gripper_cmd: np.ndarray) -> np.ndarray:
    """The planner's robot state: commanded joint targets (7) and last gripper command (1)."""
    return np.concatenate([qtarget, gripper_cmd], axis=-1).astype(np.float32)


def episode_entry(ep, start: int) -> dict:
    """The episode table's row of an episode whose frames begin at row `start`."""
    return {
        "start": start,
        "length": len(ep),
        "task": ep.task,
        "instruction": ep.instruction,
        "seed": ep.meta["seed"],
        "file": str(ep.path),
    }


def cache_key(
    data: tuple[Path, ...], cameras: tuple[str, ...], include_failed: bool, max_speed: float
) -> str:
    spec = {
        "version": CACHE_VERSION,
        "max_speed": max_speed,
        "cameras": list(cameras),
        "include_failed": include_failed,
        "manifests": [sha256_file(Path(d) / "manifest.json") for d in data],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def build_cache(
    data: tuple[Path, ...],
    cameras: tuple[str, ...],
    cache_root: Path,
    include_failed: bool = False,
    max_speed: float = 4.0,
) -> Path:
    """Decode the datasets into `cache_root/<key>/` unless that cache exists; returns its folder.

    Besides raw flow the cache keeps its polar image (float16, from the same `polar_rgb` the runtime
    calls), which would otherwise cost a tenth of every CPU training step.
    """
    key = cache_key(data, cameras, include_failed, max_speed)
    folder = Path(cache_root) / key
    if (folder / "meta.json").is_file():
        return folder
    manifests = [load_flow_manifest(d) for d in data]
    entries = [e for m in manifests for e in m["episodes"] if trainable(e, include_failed)]
    if not entries:
        raise ValueError("no successful episodes in " + ", ".join(map(str, data)))
    n = sum(e["frames"] for e in entries)
    tmp = folder.with_name(f".{key}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    arrays = None
    episodes, row = [], 0
    tasks: list[str] = []
    for d in data:
        for ep in iter_flow_episodes(d, include_failed=include_failed, cameras=cameras):
            t = len(ep)
            if arrays is None:
                h, w = ep.images[cameras[0]].shape[1:3]
                shapes = {
                    "rgb": ((n, len(cameras), h, w, 3), np.uint8),
                    "flow": ((n, len(cameras), h, w, 2), np.float16),
                    "polar": ((n, len(cameras), 3, h, w), np.float16),
                    "state": ((n, 8), np.float32),
                    "action": ((n, 8), np.float32),
                    "episode": ((n,), np.int32),
                    "step": ((n,), np.int32),
                }
                arrays = {
                    k: np.lib.format.open_memmap(tmp / f"{k}.npy", "w+", dt, s)
                    for k, (s, dt) in shapes.items()
                }
            arrays["rgb"][row : row + t] = np.stack([ep.images[c] for c in cameras], axis=1)
            flow = np.stack([ep.flow[c] for c in cameras], axis=1)  # (T, C, H, W, 2)
            arrays["flow"][row : row + t] = flow
            with torch.no_grad():
                polar = polar_rgb(torch.from_numpy(flow).float().permute(0, 1, 4, 2, 3), max_speed)
            arrays["polar"][row : row + t] = polar.numpy()
            arrays["state"][row : row + t] = state_vector(ep.state["qtarget"], ep.state["gripper_cmd"])
            arrays["action"][row : row + t] = ep.actions
            arrays["episode"][row : row + t] = len(episodes)
            arrays["step"][row : row + t] = np.arange(t)
            if ep.task not in tasks:
                tasks.append(ep.task)
            episodes.append(episode_entry(ep, row))
            row += t
    for a in arrays.values():
        a.flush()
    (tmp / "meta.json").write_text(
        json.dumps(
            {
                "version": CACHE_VERSION,
                "cameras": list(cameras),
                "frames": row,
                "tasks": tasks,
                "episodes": episodes,
                "data": [str(d) for d in data],
            },
            indent=1,
        )
    )
    if folder.exists():  # another process finished first; theirs is identical
        shutil.rmtree(tmp)
    else:
        os.replace(tmp, folder)
    return folder


def available_memory() -> int | None:
    """Bytes the kernel could hand out without swapping (Linux's MemAvailable), or None elsewhere."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


AUX = "aux.npy"


def target_state(privileged: np.ndarray, ee_pos: np.ndarray, task: str) -> np.ndarray:
    """(T, 6): the task's moving body's position relative to the TCP (m) and its velocity (m/s),
    from an episode's privileged object state (10 numbers per tracked body: pos, quat, vel)."""
    spec = TASKS[task]
    k = spec.tracked.index(spec.moving)
    body = privileged[:, 10 * k : 10 * k + 10]
    return np.concatenate([body[:, :3] - ee_pos, body[:, 7:10]], axis=1).astype(np.float32)


def ensure_aux(folder: Path) -> Path:
    """Add the auxiliary targets (`target_state` of every frame) to a cache folder that lacks them."""
    return _ensure_column(
        folder, AUX, 6, lambda ep, e: target_state(ep.privileged, ep.state["ee_pos"], e["task"])
    )


OBJECTS = "objects.npy"


def ensure_objects(folder: Path) -> Path:
    """Add the object features of every frame (`object_features`: what the estimating planner
    learns to see) to a cache folder that lacks them."""

    def features(ep, e: dict) -> np.ndarray:
        st = ep.state
        context = make_task(e["task"]).context(ep.meta["params"])
        return object_features(st["qpos"], st["gripper"], st["ee_pos"], ep.privileged, context)

    return _ensure_column(folder, OBJECTS, OBJECT_DIM, features)


def _ensure_column(folder: Path, name: str, width: int, of_episode) -> Path:
    """The (frames, width) array `name` of a cache folder, computed per episode by `of_episode(ep,
    entry)` from the episodes' state (no images) when missing; the file appears whole or not at all."""
    path = Path(folder) / name
    if path.is_file():
        return path
    meta = json.loads((Path(folder) / "meta.json").read_text())
    out = np.zeros((meta["frames"], width), np.float32)
    for e in meta["episodes"]:
        ep = read_episode(Path(e["file"]), images=False)
        out[e["start"] : e["start"] + e["length"]] = of_episode(ep, e)
    tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.save(f, out)
    os.replace(tmp, path)
    return path


@dataclass
class PlannerData:
    """Training arrays and the episode table: memory-mapped images and flow for the image planner
    (`open`), or object features in memory for a planner on state (`from_demos`)."""

    rgb: np.ndarray | None
    """(N, C, H, W, 3) uint8."""
    flow: np.ndarray | None
    """(N, C, H, W, 2) float16, pixels per stride."""
    polar: np.ndarray | None
    """(N, C, 3, H, W) float16, the polar flow image."""
    state: np.ndarray
    action: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    episodes: list[dict]
    tasks: list[str]
    cameras: tuple[str, ...]
    aux: np.ndarray | None = None
    """(N, 6) float32 auxiliary targets (see `target_state`), when asked for."""
    objects: np.ndarray | None = None
    """(N, OBJECT_DIM) float32 object features (see `object_features`): planners on state, and image
    planners that learn to estimate them."""

    @classmethod
    def from_demos(cls, data: tuple[Path, ...], include_failed: bool = False) -> PlannerData:
        """The state track's arrays from demonstration datasets, read without images (a few
        seconds for 900 episodes; nothing is cached on disk)."""
        columns: dict[str, list[np.ndarray]] = {
            k: [] for k in ("state", "action", "objects", "episode", "step")
        }
        episodes: list[dict] = []
        tasks: list[str] = []
        row = 0
        for d in data:
            for ep in iter_episodes(d, include_failed=include_failed, images=False):
                t, st = len(ep), ep.state
                context = make_task(ep.task).context(ep.meta["params"])
                columns["state"].append(state_vector(st["qtarget"], st["gripper_cmd"]))
                columns["action"].append(ep.actions.astype(np.float32))
                columns["objects"].append(
                    object_features(st["qpos"], st["gripper"], st["ee_pos"], ep.privileged, context)
                )
                columns["episode"].append(np.full(t, len(episodes), np.int32))
                columns["step"].append(np.arange(t, dtype=np.int32))
                if ep.task not in tasks:
                    tasks.append(ep.task)
                episodes.append(episode_entry(ep, row))
                row += t
        if not episodes:
            raise ValueError("no successful episodes in " + ", ".join(map(str, data)))
        arrays = {k: np.concatenate(v) for k, v in columns.items()}
        return cls(rgb=None, flow=None, polar=None, **arrays, episodes=episodes, tasks=tasks, cameras=())

    @classmethod
    def open(cls, folder: Path, aux: bool = False, objects: bool = False) -> PlannerData:
        """A cache folder's arrays, memory-mapped; with `aux` / `objects` the auxiliary targets and
        the object features too (computed from the episodes the first time)."""
        meta = json.loads((Path(folder) / "meta.json").read_text())
        arrays = {k: np.load(Path(folder) / f"{k}.npy", mmap_mode="r") for k in ARRAYS}
        if aux:
            arrays["aux"] = np.load(ensure_aux(folder))
        if objects:
            arrays["objects"] = np.load(ensure_objects(folder))
        return cls(**arrays, episodes=meta["episodes"], tasks=meta["tasks"], cameras=tuple(meta["cameras"]))

    def warm(self, names: tuple[str, ...], budget: float = 0.7) -> int:
        """Read the memory-mapped arrays `names` through once, in order, so that training's random
        rows come from the page cache, not the disk: cold, a random row of the rgb and polar arrays
        costs 33 ms here, 29 times a warm one (`experiments/cache_warm.py`): a cache larger than what
        the page cache kept made perception steps 2-3x slower.
        Skipped when they would take more than `budget` of the memory available; returns the bytes read.
        """
        arrays = [a for a in (getattr(self, n) for n in names) if isinstance(a, np.memmap)]
        size = sum(a.nbytes for a in arrays)
        free = available_memory()
        if not arrays or free is None or size > budget * free:
            return 0
        for a in arrays:
            rows = max(1, (64 << 20) // max(1, a[0].nbytes))  # 64 MiB at a time
            for i in range(0, len(a), rows):
                np.asarray(a[i : i + rows]).reshape(-1).view(np.uint8)[::4096].max()  # a byte a page
        return size

    def split(self, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Train and validation episode ids: per task, a seeded share held out (one at least, when a
        task has two or more episodes)."""
        rng = np.random.default_rng(seed)
        train, val = [], []
        for task in self.tasks:
            ids = np.array([i for i, e in enumerate(self.episodes) if e["task"] == task])
            rng.shuffle(ids)
            k = max(1, round(val_fraction * len(ids))) if len(ids) >= 2 and val_fraction > 0 else 0
            val += ids[:k].tolist()
            train += ids[k:].tolist()
        return np.sort(np.array(train, int)), np.sort(np.array(val, int))

    def frames_of(self, episode_ids: np.ndarray) -> np.ndarray:
        """Row indices of every frame of the given episodes."""
        rows = [
            np.arange(self.episodes[i]["start"], self.episodes[i]["start"] + self.episodes[i]["length"])
            for i in episode_ids
        ]
        return np.concatenate(rows) if rows else np.zeros(0, int)

    def text(self, vocab_size: int, max_len: int) -> tuple[np.ndarray, np.ndarray]:
        """Token ids and masks of every episode's instruction, (E, L) each."""
        pairs = [tokenize(e["instruction"], vocab_size, max_len) for e in self.episodes]
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def shift_indices(
    step: np.ndarray, length: np.ndarray, shift: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the time-shift augmentation, within each sample's episode.

    A sample at step t with shift d takes its robot state from t + d (clipped to the episode) and
    its target chunk from the actions t + d .. t + d + H - 1. Returns the state steps (B,), the
    chunk steps (B, H) clipped to the last step, and (B, H) True where a chunk step is real rather
    than past the episode's end.
    """
    state_step = np.minimum(step + shift, length - 1)
    chunk = state_step[:, None] + np.arange(horizon)[None]
    valid = chunk < length[:, None]
    return state_step, np.minimum(chunk, (length - 1)[:, None]), valid


def planner_training_data(planner: Path, cfg, objects: bool = False) -> tuple[PlannerData, dict]:
    """The training data of a trained planner (its cache, rebuilt if gone) and its run's settings
    (config.json: data, split, seed): what the analyses under benchmarks/ read a checkpoint against.
    `cfg` is the planner's model config (cameras, flow speed)."""
    run = json.loads((Path(planner) / "config.json").read_text())
    folder = build_cache(
        tuple(Path(d) for d in run["data"]),
        cfg.cameras,
        Path(run["cache_dir"]),
        run["include_failed"],
        cfg.flow_max_speed,
    )
    return PlannerData.open(folder, objects=objects), run
