"""export lerobot: a demonstrations (or DAgger) dataset as a LeRobotDataset v3.0 folder, what
LeRobot's ACT, Diffusion Policy and SmolVLA train on.

The folder (LeRobot's layout, written with pyarrow and PyAV, no lerobot needed):
- `meta/info.json`: codebase_version v3.0, fps, the features and where their files lie;
- `meta/stats.json`: per feature min, max, mean, std, count and the 1/10/50/90/99% quantiles (images
  per channel, in [0, 1]);
- `meta/tasks.parquet`: each instruction (the task) and its task_index;
- `meta/episodes/chunk-000/file-000.parquet`: per episode its length, tasks, rows in the data file,
  its span in each camera's video and its stats;
- `data/chunk-000/file-000.parquet`: a row per frame: observation.state (the 7 commanded joint
  targets, then the gripper command: what the planner reads), action (DynBench's: 7 joint-target
  deltas, then the gripper), timestamp, frame_index, episode_index, index, task_index;
- `videos/observation.images.<camera>/chunk-000/file-NNN.mp4`: the episodes one after another, H.264
  yuv420p at the control rate (a new file past 200 MB).
Beside it, dsdyn's config.json and manifest.json (the dataset and every episode file's sha256), so an
export names what it came from.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from dsdyn.configs.export import RUN_OPTIONS, ExportLerobotConfig
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    atomic_path,
    begin_output,
    file_sha256,
    verify_file,
    write_json_atomic,
    write_manifest,
)
from dsdyn.io.episodes import load_dataset_manifest, read_episode, trainable
from dsdyn.io.video import H264File

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
CHUNK_SIZE = 1000  # files per chunk folder
DATA_FILE_MB, VIDEO_FILE_MB = 100, 200  # LeRobot's defaults: a new file past these
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STATE_NAMES = [*(f"joint_{i}_target" for i in range(1, 8)), "gripper_command"]
ACTION_NAMES = [*(f"joint_{i}_delta" for i in range(1, 8)), "gripper"]


def video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def stats_of(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's statistics of (N, D) values over N: min, max, mean, std, count, quantiles."""
    values = np.asarray(values, np.float64)
    out = {
        "min": values.min(0),
        "max": values.max(0),
        "mean": values.mean(0),
        "std": values.std(0),
        "count": np.array([len(values)]),
    }
    for q, v in zip(QUANTILES, np.quantile(values, QUANTILES, axis=0)):
        out[f"q{round(q * 100):02d}"] = v
    return out


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of (T, H, W, 3) uint8 frames in [0, 1], shaped (3, 1, 1) as LeRobot's
    (over every hundredth frame, as LeRobot samples an episode's; count: the frames sampled)."""
    sampled = frames[:: max(1, len(frames) // 100)]
    out = {k: v.reshape(3, 1, 1) for k, v in stats_of(sampled.reshape(-1, 3) / 255.0).items() if k != "count"}
    return out | {"count": np.array([len(sampled)])}


def merge_stats(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The dataset's statistics from its episodes': exact min, max, mean and std (pooled), count,
    quantiles as the count-weighted mean of the episodes' (as LeRobot aggregates them)."""
    counts = np.array([p["count"][0] for p in parts], np.float64)
    w = (counts / counts.sum()).reshape(-1, *[1] * parts[0]["mean"].ndim)
    mean = (w * np.stack([p["mean"] for p in parts])).sum(0)
    second = (w * np.stack([p["std"] ** 2 + p["mean"] ** 2 for p in parts])).sum(0)
    out = {
        "min": np.min([p["min"] for p in parts], 0),
        "max": np.max([p["max"] for p in parts], 0),
        "mean": mean,
        "std": np.sqrt(np.maximum(second - mean**2, 0)),
        "count": np.array([int(counts.sum())]),
    }
    for key in parts[0]:
        if key.startswith("q"):
            out[key] = (w * np.stack([p[key] for p in parts])).sum(0)
    return out


class VideoFiles:
    """One camera's mp4s: episodes appended frame after frame (pts at 1 / fps), a new file once one
    passes VIDEO_FILE_MB; each written aside and renamed when closed (`H264File`)."""

    def __init__(self, root: Path, key: str, fps: int, crf: int):
        self.root, self.key, self.fps, self.crf = root, key, fps, crf
        self.file_index = -1
        self._file: H264File | None = None

    def _open(self) -> None:
        self.close()
        self.file_index += 1
        if self.file_index >= CHUNK_SIZE:
            raise DsdynError(
                f"more than {CHUNK_SIZE} video files of {self.key}: export fewer episodes at once"
            )
        path = self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=0, file_index=self.file_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        # a keyframe every 2 frames, as LeRobot encodes: any frame decodes without the episode's start
        self._file = H264File(path, self.fps, {"crf": str(self.crf), "g": "2", "preset": "medium"})

    def add_episode(self, frames: np.ndarray) -> tuple[int, float, float]:
        """Append an episode's (T, H, W, 3) uint8 frames; returns (file index, from, to timestamp)."""
        if self._file is None or self._file.tmp.stat().st_size > VIDEO_FILE_MB * 1e6:
            self._open()
        start = self._file.frames
        for image in frames:
            self._file.write(image)
        return self.file_index, start / self.fps, self._file.frames / self.fps

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def abandon(self) -> None:
        if self._file is not None:
            self._file.abandon()
            self._file = None


def _write_parquet(table, path: Path) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def _tasks_table(tasks: dict[str, int]):
    """meta/tasks.parquet: task_index by task, the instruction as the pandas index LeRobot reads it by
    (its pandas metadata written here: dsdyn does not need pandas)."""
    import pyarrow as pa

    columns = [
        {
            "name": "task_index",
            "field_name": "task_index",
            "pandas_type": "int64",
            "numpy_type": "int64",
            "metadata": None,
        },
        {
            "name": "task",
            "field_name": "task",
            "pandas_type": "unicode",
            "numpy_type": "object",
            "metadata": None,
        },
    ]
    pandas = {"index_columns": ["task"], "column_indexes": [], "columns": columns, "attributes": {}}
    table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()), "task": list(tasks)})
    return table.replace_schema_metadata({"pandas": json.dumps(pandas)})


def _features(cameras: tuple[str, ...], size: int, fps: int) -> dict[str, dict]:
    video = {
        video_key(c): {
            "dtype": "video",
            "shape": [size, size, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": size,
                "video.width": size,
                "video.codec": "h264",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
        for c in cameras
    }
    return {
        **video,
        "observation.state": {"dtype": "float32", "shape": [8], "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": [8], "names": ACTION_NAMES},
        **{
            k: {"dtype": "float32" if k == "timestamp" else "int64", "shape": [1], "names": None}
            for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")
        },
    }


def run(cfg: ExportLerobotConfig) -> Path:
    """Export; returns the output folder."""
    import pyarrow as pa

    if not 0 <= cfg.crf <= 51:
        raise DsdynError(f"--crf takes H.264's quality scale, 0 (lossless) to 51, not {cfg.crf}")
    source = load_dataset_manifest(cfg.dataset)
    entries = [
        e
        for e in source["episodes"]
        if trainable(e, cfg.include_failed) and (cfg.tasks is None or e["task"] in cfg.tasks)
    ]
    if cfg.tasks is not None:
        absent = sorted(set(cfg.tasks) - {e["task"] for e in source["episodes"]})
        if absent:
            raise DsdynError(f"{cfg.dataset} has no episodes of {', '.join(absent)}")
    if not entries:
        raise DsdynError(f"{cfg.dataset}: no episode to export (all failed? pass --include-failed)")
    dcfg = source["config"]
    cameras, size = tuple(dcfg.get("cameras") or ()), int(dcfg.get("image_size", 64))
    if not cameras:
        raise DsdynError(
            f"{cfg.dataset} was recorded without cameras: LeRobot's policies read images; "
            "record one with `dsdyn generate-demos --cameras front,wrist`"
        )
    for e in entries:  # every file checked before anything is written
        verify_file(
            cfg.dataset / e["file"],
            e.get("sha256"),
            f"redo it with `dsdyn generate-demos --out {cfg.dataset} --resume`",
        )
    out = Path(cfg.out)
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="export")
    fps = int(read_episode(cfg.dataset / entries[0]["file"], images=False).meta.get("control_hz", 30))
    videos = {c: VideoFiles(out, video_key(c), fps, cfg.crf) for c in cameras}
    tasks: dict[str, int] = {}
    columns: dict[str, list] = {
        k: []
        for k in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "task_index")
    }
    episodes: list[dict] = []
    stats: list[dict[str, dict]] = []
    total = 0
    try:
        for index, entry in enumerate(entries):
            ep = read_episode(cfg.dataset / entry["file"])
            n = len(ep)
            task_index = tasks.setdefault(ep.instruction, len(tasks))
            state = np.concatenate([ep.state["qtarget"], ep.state["gripper_cmd"]], 1).astype(np.float32)
            steps = np.arange(n)
            columns["observation.state"].append(state)
            columns["action"].append(ep.actions.astype(np.float32))
            columns["timestamp"].append((steps / fps).astype(np.float32))
            columns["frame_index"].append(steps)
            columns["episode_index"].append(np.full(n, index))
            columns["task_index"].append(np.full(n, task_index))
            row = {
                "episode_index": index,
                "tasks": [ep.instruction],
                "length": n,
                "data/chunk_index": 0,
                "data/file_index": 0,
                "dataset_from_index": total,
                "dataset_to_index": total + n,
            }
            ep_stats = {
                "observation.state": stats_of(state),
                "action": stats_of(ep.actions),
                "timestamp": stats_of(steps[:, None] / fps),
                "frame_index": stats_of(steps[:, None]),
                "episode_index": stats_of(np.full((n, 1), index)),
                "index": stats_of(total + steps[:, None]),
                "task_index": stats_of(np.full((n, 1), task_index)),
            }
            for c in cameras:
                file_index, start, end = videos[c].add_episode(ep.images[c])
                key = video_key(c)
                row |= {
                    f"videos/{key}/chunk_index": 0,
                    f"videos/{key}/file_index": file_index,
                    f"videos/{key}/from_timestamp": start,
                    f"videos/{key}/to_timestamp": end,
                }
                ep_stats[key] = image_stats(ep.images[c])
            row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            row |= {
                f"stats/{feature}/{name}": np.asarray(v).reshape(-1).tolist()
                for feature, s in ep_stats.items()
                for name, v in s.items()
            }
            episodes.append(row)
            stats.append(ep_stats)
            total += n
        for v in videos.values():
            v.close()
    except BaseException:
        for v in videos.values():
            v.abandon()
        raise

    state, action = np.concatenate(columns["observation.state"]), np.concatenate(columns["action"])
    data = pa.table(
        {
            "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel(), pa.float32()), 8),
            "action": pa.FixedSizeListArray.from_arrays(pa.array(action.ravel(), pa.float32()), 8),
            "timestamp": pa.array(np.concatenate(columns["timestamp"]), pa.float32()),
            "frame_index": pa.array(np.concatenate(columns["frame_index"]), pa.int64()),
            "episode_index": pa.array(np.concatenate(columns["episode_index"]), pa.int64()),
            "index": pa.array(np.arange(total), pa.int64()),
            "task_index": pa.array(np.concatenate(columns["task_index"]), pa.int64()),
        }
    )
    if data.nbytes > DATA_FILE_MB * 1e6:
        log.warning(
            "the data file holds %.0f MB (LeRobot splits past %d MB; it reads one as well)",
            data.nbytes / 1e6,
            DATA_FILE_MB,
        )
    _write_parquet(data, out / DATA_PATH.format(chunk_index=0, file_index=0))
    _write_parquet(pa.Table.from_pylist(episodes), out / EPISODES_PATH)
    _write_parquet(_tasks_table(tasks), out / "meta/tasks.parquet")
    dataset_stats = {f: merge_stats([s[f] for s in stats]) for f in stats[0]}
    write_json_atomic(
        out / "meta/stats.json",
        {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in dataset_stats.items()},
    )
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": dcfg.get("robot", "panda"),
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": CHUNK_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": _features(cameras, size, fps),
    }
    write_json_atomic(out / "meta/info.json", info)
    write_manifest(
        out,
        "dsdyn.lerobot-export/1",
        "export lerobot",
        settings,
        None,
        inputs=[
            {
                "kind": "dataset",
                "path": str(cfg.dataset),
                "manifest_sha256": file_sha256(cfg.dataset / "manifest.json"),
            }
        ],
        episodes=[
            {
                "episode_index": i,
                "file": e["file"],
                "sha256": e.get("sha256"),
                "task": e["task"],
                "seed": e["seed"],
            }
            for i, e in enumerate(entries)
        ],
        final={"episodes": len(episodes), "frames": total, "tasks": len(tasks)},
    )
    return out
