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
from dsdyn.errors import DsdynError
from dsdyn.flow.encode import polar_rgb
from dsdyn.io.artifacts import sha256_file
from dsdyn.io.episodes import iter_episodes, read_episode, trainable
from dsdyn.io.flow_episodes import load_flow_manifest, read_flow_meta, read_listed_flow_episode, redo_flow
from dsdyn.models.exposure import Exposure, measure_exposure
from dsdyn.models.inputs import OBJECT_DIM, object_features
from dsdyn.models.planner.config import VARIANTS, PlannerConfig
from dsdyn.models.tokenizer import tokenize
from dsdyn.parallel import parallel_map

CACHE_VERSION = 4
ARRAYS = ("rgb", "state", "action", "episode", "step")
"""The columns every cache has; `COLUMNS` adds those only some planners read, each built when first
asked for (a polar planner's cache holds no raw flow, 2.7 of 8.7 GB on the 900 demonstrations)."""
COLUMNS = ("flow", "polar", "aux", "objects")
MOTION = ("flow", "polar")
EPISODES_PER_WORKER = 100
"""A worker process costs a few seconds to start (its imports): fewer episodes each run in one."""


def cache_columns(model: PlannerConfig) -> tuple[str, ...]:
    """The `COLUMNS` an image planner of this config trains on: its motion input, as cached, and the
    targets of its heads."""
    motion = {"polar": ("polar",), "direct": ("flow",)}.get(VARIANTS[model.variant].motion, ())
    heads = (("aux",) if model.aux_dim > 0 else ()) + (("objects",) if model.estimates_objects else ())
    return motion + heads


def state_vector(qtarget: np.ndarray, gripper_cmd: np.ndarray) -> np.ndarray:
    """The planner's robot state: commanded joint targets (7) and last gripper command (1)."""
    return np.concatenate([qtarget, gripper_cmd], axis=-1).astype(np.float32)


def episode_entry(ep, start: int) -> dict:
    """The episode table's row of an episode whose frames begin at row `start`."""
    return {
        "start": start,
        "length": len(ep),
        "task": ep.task,
        "dynbench": ep.meta.get("dynbench", "v0"),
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
    columns: tuple[str, ...] = MOTION,
    workers: int = 1,
) -> Path:
    """Decode the datasets into `cache_root/<key>/` unless that cache exists, with `columns` (of
    `COLUMNS`) besides `ARRAYS`, in `workers` processes; returns its folder.

    Besides raw flow the cache can keep its polar image (float16, from the same `polar_rgb` the runtime
    calls), which would otherwise cost a tenth of every CPU training step. The folder appears only
    when complete, and so does each column added to it later (`add_columns`).
    """
    unknown = set(columns) - set(COLUMNS)
    if unknown:
        raise ValueError(f"unknown cache columns {sorted(unknown)}; choose from {COLUMNS}")
    key = cache_key(data, cameras, include_failed, max_speed)
    folder = Path(cache_root) / key
    if (folder / "meta.json").is_file():
        return add_columns(folder, columns, workers)
    parts = _cache_parts(data, include_failed)
    if not parts:
        raise ValueError("no successful episodes in " + ", ".join(map(str, data)))
    tmp = folder.with_name(f".{key}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    first = parts[0]
    h, w = read_episode(_source(first), cameras=cameras[:1]).images[cameras[0]].shape[1:3]
    meta = {
        "version": CACHE_VERSION,
        "cameras": list(cameras),
        "image_size": [h, w],
        "max_speed": max_speed,
        "frames": sum(p["frames"] for p in parts),
        "data": [str(d) for d in data],
        "include_failed": include_failed,
    }
    names = (*ARRAYS, *columns)
    episodes = _fill(tmp, meta, parts, names, {c: f"{c}.npy" for c in names}, workers)
    tasks = list(dict.fromkeys(e["task"] for e in episodes))
    (tmp / "meta.json").write_text(json.dumps(meta | {"tasks": tasks, "episodes": episodes}, indent=1))
    if folder.exists():  # another process finished first; theirs is identical
        shutil.rmtree(tmp)
        return add_columns(folder, columns, workers)
    os.replace(tmp, folder)
    return folder


def add_columns(folder: Path, columns: tuple[str, ...], workers: int = 1) -> Path:
    """Add the `columns` a cache folder lacks, in one pass over its episodes (their images read only
    when a column needs them); each file appears whole or not at all. Returns the folder."""
    folder = Path(folder)
    missing = [c for c in columns if not (folder / f"{c}.npy").is_file()]
    if not missing:
        return folder
    meta = json.loads((folder / "meta.json").read_text())
    parts = _cache_parts(tuple(Path(d) for d in meta["data"]), meta["include_failed"])
    files = {c: f".{c}.npy.{os.getpid()}.tmp" for c in missing}
    try:
        _fill(folder, meta, parts, tuple(missing), files, workers)
        for c, name in files.items():
            os.replace(folder / name, folder / f"{c}.npy")
    finally:
        for name in files.values():
            (folder / name).unlink(missing_ok=True)
    return folder


def _cache_parts(data: tuple[Path, ...], include_failed: bool) -> list[dict]:
    """The trainable episodes of the flow datasets in manifest order: each one's manifest entry
    (file, sha256, frames, task) with its dataset's folder, the source dataset's folder and its first
    row in the cache (from the manifests alone)."""
    parts, row = [], 0
    for d in data:
        manifest = load_flow_manifest(d)
        source_root = str(manifest["source"]["path"])
        for e in manifest["episodes"]:
            if trainable(e, include_failed):
                parts.append(dict(e, root=str(d), source_root=source_root, start=row))
                row += e["frames"]
    return parts


def source_hashes(data: tuple[Path, ...], include_failed: bool) -> list[str | None]:
    """The sha256 of each cache episode's demonstration file (as extract-flow recorded it), in the
    cache's episode order (from the flow manifests alone)."""
    return [p.get("source_sha256") for p in _cache_parts(tuple(data), include_failed)]


def _source(part: dict) -> Path:
    """The source episode (images, state) of a `_cache_parts` entry, as its flow file names it."""
    return Path(part["source_root"]) / read_flow_meta(Path(part["root"]) / part["file"])[0]["source_file"]


def _shapes(meta: dict) -> dict[str, tuple[tuple[int, ...], type]]:
    n, c, (h, w) = meta["frames"], len(meta["cameras"]), meta["image_size"]
    return {
        "rgb": ((n, c, h, w, 3), np.uint8),
        "flow": ((n, c, h, w, 2), np.float16),
        "polar": ((n, c, 3, h, w), np.float16),
        "state": ((n, 8), np.float32),
        "action": ((n, 8), np.float32),
        "episode": ((n,), np.int32),
        "step": ((n,), np.int32),
        "aux": ((n, 6), np.float32),
        "objects": ((n, OBJECT_DIM), np.float32),
    }


def _fill(
    folder: Path, meta: dict, parts: list[dict], columns: tuple[str, ...], files: dict[str, str], workers: int
) -> list[dict]:
    """Write `columns` of every episode into `folder / files[column]` (created here), the episodes
    split among `workers` processes that each write their own rows; returns the episode table."""
    workers = min(workers, max(1, len(parts) // EPISODES_PER_WORKER))
    shapes = _shapes(meta)
    for c in columns:
        shape, dtype = shapes[c]
        np.lib.format.open_memmap(folder / files[c], "w+", dtype, shape).flush()
    indexed = [dict(p, episode=i) for i, p in enumerate(parts)]  # its row in the episode table
    # contiguous runs of episodes, several per worker so that an uneven one does not leave a core idle
    size = max(1, len(indexed) // (4 * max(1, workers)))
    # a process per core, a thread per process (two a process spun against each other: 2.5x slower)
    threads = 1 if workers > 1 else torch.get_num_threads()
    jobs = [
        (str(folder), meta, indexed[i : i + size], columns, files, threads)
        for i in range(0, len(indexed), size)
    ]
    episodes = [e for rows in parallel_map(_fill_part, jobs, workers) for e in rows]
    return sorted(episodes, key=lambda e: e["start"])


def _fill_part(job: tuple[str, dict, list[dict], tuple[str, ...], dict[str, str], int]) -> list[dict]:
    """`_fill`'s work on a run of episodes (in a worker process): their rows of every column."""
    folder, meta, parts, columns, files, threads = job
    torch.set_num_threads(threads)
    cameras, max_speed = tuple(meta["cameras"]), meta["max_speed"]
    out = {c: _RowWriter(Path(folder) / files[c]) for c in columns}
    images = "rgb" in columns
    episodes = []
    for p in parts:
        if set(columns) & set(MOTION):
            ep = read_listed_flow_episode(p["root"], p, p["source_root"], cameras=cameras, images=images)
        else:  # no motion column: the source episode, its images only for the rgb column
            ep = read_episode(_source(p), cameras=cameras, images=images)
        if len(ep) != p["frames"]:
            where = Path(p["root"]) / p["file"]
            raise ValueError(
                f"{where}: {len(ep)} frames, its manifest says {p['frames']}; {redo_flow(p['root'])}"
            )
        for c in columns:
            out[c].write(p["start"], _column(c, ep, p, cameras, max_speed))
        episodes.append(episode_entry(ep, p["start"]))
    for w in out.values():
        w.close()
    return episodes


class _RowWriter:
    """Writes rows into an existing .npy file in place with plain file writes: a quarter of the time
    of assigning through a memory map here (a fault on every fresh page, then a flush)."""

    def __init__(self, path: Path):
        header = np.load(path, mmap_mode="r")
        self.offset, self.row, self.dtype = header.offset, header[0].nbytes, header.dtype
        self.fd = os.open(path, os.O_WRONLY)

    def write(self, start: int, rows: np.ndarray) -> None:
        data = np.ascontiguousarray(rows, self.dtype)
        os.pwrite(self.fd, data.data, self.offset + start * self.row)

    def close(self) -> None:
        os.close(self.fd)


def _column(name: str, ep, part: dict, cameras: tuple[str, ...], max_speed: float) -> np.ndarray:
    """One episode's rows of a cache column."""
    st = ep.state
    if name == "rgb":
        return np.stack([ep.images[c] for c in cameras], axis=1)
    if name in MOTION:
        flow = np.stack([ep.flow[c] for c in cameras], axis=1)  # (T, C, H, W, 2)
        if name == "flow":
            return flow
        with torch.no_grad():  # cast to float16 by torch: a tenth of numpy's time
            return polar_rgb(torch.from_numpy(flow).float().permute(0, 1, 4, 2, 3), max_speed).half().numpy()
    if name == "state":
        return state_vector(st["qtarget"], st["gripper_cmd"])
    if name == "action":
        return ep.actions
    if name == "episode":
        return np.full(len(ep), part["episode"], np.int32)
    if name == "step":
        return np.arange(len(ep), dtype=np.int32)
    if name == "aux":
        return target_state(ep.privileged, st["ee_pos"], part["task"])
    if name == "objects":
        context = make_task(part["task"]).context(ep.meta["params"])
        return object_features(st["qpos"], st["gripper"], st["ee_pos"], ep.privileged, context)
    raise ValueError(f"unknown cache column {name!r}")


def available_memory() -> int | None:
    """Bytes the kernel could hand out without swapping (Linux's MemAvailable), or None elsewhere."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def target_state(privileged: np.ndarray, ee_pos: np.ndarray, task: str) -> np.ndarray:
    """(T, 6): the task's moving body's position relative to the TCP (m) and its velocity (m/s),
    from an episode's privileged object state (10 numbers per tracked body: pos, quat, vel)."""
    spec = TASKS[task]
    k = spec.tracked.index(spec.moving)
    body = privileged[:, 10 * k : 10 * k + 10]
    return np.concatenate([body[:, :3] - ee_pos, body[:, 7:10]], axis=1).astype(np.float32)


@dataclass
class PlannerData:
    """Training arrays and the episode table: memory-mapped images and flow for the image planner
    (`open`), or object features in memory for a planner on state (`from_demos`)."""

    rgb: np.ndarray | None
    """(N, C, H, W, 3) uint8."""
    state: np.ndarray
    action: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    episodes: list[dict]
    tasks: list[str]
    cameras: tuple[str, ...]
    flow: np.ndarray | None = None
    """(N, C, H, W, 2) float16, pixels per stride (a cache built with the "flow" column)."""
    polar: np.ndarray | None = None
    """(N, C, 3, H, W) float16, the polar flow image (a cache built with the "polar" column)."""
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
    def open(cls, folder: Path, aux: bool = False, objects: bool = False, workers: int = 1) -> PlannerData:
        """A cache folder's arrays, memory-mapped (the motion columns it has); with `aux` / `objects`
        the auxiliary targets and the object features too (added to the folder the first time)."""
        folder = Path(folder)
        add_columns(folder, ("aux",) * aux + ("objects",) * objects, workers)
        meta = json.loads((folder / "meta.json").read_text())
        arrays = {k: np.load(folder / f"{k}.npy", mmap_mode="r") for k in ARRAYS}
        arrays |= {
            k: np.load(folder / f"{k}.npy", mmap_mode="r") for k in MOTION if (folder / f"{k}.npy").is_file()
        }
        if aux:
            arrays["aux"] = np.load(folder / "aux.npy")
        if objects:
            arrays["objects"] = np.load(folder / "objects.npy")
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
        columns=cache_columns(cfg),
    )
    return PlannerData.open(folder, objects=objects), run


def planner_exposure(planner: Path, cfg: PlannerConfig, kept: Exposure | None) -> Exposure:
    """The light of a planner's training images: what its checkpoint keeps (`kept`), or, for one
    trained before it was kept, measured again on its training data (its cache, rebuilt if gone)."""
    if kept is not None:
        return kept
    try:
        data, _ = planner_training_data(planner, cfg)
    except (OSError, KeyError, DsdynError) as exc:
        raise DsdynError(
            f"planner {planner} keeps no exposure reference and its training data cannot be read ({exc}): "
            "retrain it to use --auto-exposure"
        ) from exc
    if data.rgb is None:
        raise DsdynError(f"planner {planner} reads no camera images: --auto-exposure is for image planners")
    return measure_exposure(data.rgb, data.cameras)
