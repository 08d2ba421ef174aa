"""extract-flow: dense optical flow for every episode of a demonstration dataset."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dsdyn.configs.extract_flow import RUN_OPTIONS, ExtractFlowConfig
from dsdyn.errors import DsdynError
from dsdyn.flow.backends import FlowSpec, make_flow
from dsdyn.io.artifacts import (
    MANIFEST,
    begin_output,
    config_dict,
    damaged,
    recorded_hashes,
    sha256_file,
    verify_file,
    write_manifest,
)
from dsdyn.io.episodes import EpisodeError, load_dataset_manifest, read_frames
from dsdyn.io.flow_episodes import FLOW_SCHEMA, preview_images, read_flow_meta, write_flow_episode
from dsdyn.parallel import parallel_map
from dsdyn.stages.common import by_task, print_table, track

log = logging.getLogger(__name__)
FLOWSET_SCHEMA = "dsdyn.flowset/1"


def flow_episode(
    source: Path,
    dest: Path,
    entry: dict[str, Any],
    spec: FlowSpec,
    cameras: tuple[str, ...],
    previews: bool = True,
) -> dict[str, Any]:
    """Compute and write the flow of one source episode (with its polar previews, if `previews`);
    returns its manifest entry."""
    start = time.perf_counter()
    verify_file(source, entry.get("sha256"), "redo it with `dsdyn generate-demos --resume` on its dataset")
    images = read_frames(source, cameras)
    backend = make_flow(spec)
    flows = {cam: backend.sequence(images[cam]) for cam in cameras}
    frames = len(images[cameras[0]])
    shown = {cam: preview_images(flows[cam], spec.max_speed) for cam in cameras} if previews else {}
    magnitude = {cam: mean_speed(f) for cam, f in flows.items()}
    meta = {
        "source_file": entry["file"],
        "source_sha256": entry["sha256"],
        "task": entry["task"],
        "seed": entry["seed"],
        "flow": config_dict(spec),
        "cameras": list(cameras),
    }
    write_flow_episode(dest, meta, flows, shown, {"frames": frames, "mean_magnitude": magnitude})
    return _entry(entry, dest, frames, magnitude, time.perf_counter() - start)


def mean_speed(flow: np.ndarray) -> float:
    """Mean |flow| (pixels per stride) of a (..., 2) flow: OpenCV's magnitude, a sixth of the time of
    np.hypot on the interleaved (dx, dy) (within a float32 rounding of it)."""
    dx, dy = (np.ascontiguousarray(flow[..., i]).reshape(-1, 1) for i in (0, 1))
    return float(cv2.magnitude(dx, dy).mean())


def _entry(
    source: dict[str, Any], dest: Path, frames: int, magnitude: dict[str, float], seconds: float
) -> dict[str, Any]:
    return {
        "task": source["task"],
        "dynbench": source.get("dynbench", "v0"),
        "index": source["index"],
        "seed": source["seed"],
        "file": source["file"],
        "source_sha256": source["sha256"],
        "success": source["success"],
        "frames": frames,
        "mean_magnitude": magnitude,
        "sha256": sha256_file(dest),
        "seconds": seconds,
        **({"driver": source["driver"]} if "driver" in source else {}),
    }


def existing_entry(
    out: Path, source: dict[str, Any], cfg: ExtractFlowConfig, recorded: dict[str, str] | None = None
) -> dict[str, Any] | None:
    """The entry of a flow episode already on disk, if complete, made from this source and spec and,
    where the previous manifest recorded its sha256 (`recorded`), still those bytes."""
    dest = out / source["file"]
    if not dest.exists():
        return None
    if damaged(dest, (recorded or {}).get(source["file"])):
        log.warning("redoing %s: damaged (not the bytes its manifest recorded)", dest)
        return None
    try:
        meta, summary = read_flow_meta(dest)
    except EpisodeError as exc:
        log.warning("redoing %s", exc)
        return None
    if meta["source_sha256"] != source["sha256"] or meta["flow"] != config_dict(cfg.flow):
        return None
    return _entry(source, dest, summary["frames"], summary["mean_magnitude"], 0.0)


def _work(args: tuple[str, str, dict[str, Any], FlowSpec, tuple[str, ...], bool]) -> dict[str, Any]:
    source_root, out, entry, spec, cameras, previews = args
    # One OpenCV thread a call: the episodes run two at a time already (threads or processes), so
    # two DIS calls of two threads each would share two cores (at scale, 900 episodes with --workers
    # 2: 1960 against 1860 camera frames/s, one run each, within this machine's drift).
    cv2.setNumThreads(1)
    return flow_episode(
        Path(source_root) / entry["file"], Path(out) / entry["file"], entry, spec, cameras, previews
    )


def shows_preview(entry: dict[str, Any], previews: int | None) -> bool:
    """Whether this source episode's flow carries previews: the first `previews` of each task."""
    return previews is None or entry["index"] < previews


def run(cfg: ExtractFlowConfig) -> Path:
    """Compute flow for every episode of cfg.input; returns the flow dataset folder."""
    source_root, out = Path(cfg.input), Path(cfg.out)
    if source_root.resolve() == out.resolve():
        raise DsdynError("--out must differ from --in: extract-flow never modifies its input")
    source = load_dataset_manifest(source_root)
    available = set(source["config"]["cameras"])
    missing = [c for c in cfg.cameras if c not in available]
    if missing:
        raise DsdynError(
            f"{source_root} has no camera {', '.join(missing)} (it has {', '.join(sorted(available))})"
        )
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="flow extraction")
    recorded = recorded_hashes(out) if cfg.resume else {}

    entries: dict[str, dict[str, Any]] = {}
    todo = []
    for entry in source["episodes"]:
        done = existing_entry(out, entry, cfg, recorded) if cfg.resume else None
        if done is None:
            todo.append(entry)
        else:
            entries[entry["file"]] = done

    start = time.perf_counter()
    work = [
        (str(source_root), str(out), e, cfg.flow, cfg.cameras, shows_preview(e, cfg.previews)) for e in todo
    ]
    # Two threads per process: flow, PNG decoding, JPEG encoding and LZ4 release the GIL, so one
    # episode's decoding overlaps another's flow (1.4x on 2 cores, benchmarks/flow_speed.py).
    threads = cv2.getNumThreads()
    try:
        results = parallel_map(_work, work, cfg.workers, threads=2)
        for entry in track(results, len(source["episodes"]), len(entries), "flow"):
            entries[entry["file"]] = entry
    finally:
        cv2.setNumThreads(threads)  # _work's setting, where episodes ran in this process
    seconds = time.perf_counter() - start

    ordered = [entries[e["file"]] for e in source["episodes"]]
    source = {"path": str(source_root.resolve()), "manifest_sha256": sha256_file(source_root / MANIFEST)}
    write_manifest(
        out,
        FLOWSET_SCHEMA,
        "extract-flow",
        settings,
        None,
        episode_schema=FLOW_SCHEMA,
        source=source,
        episodes=ordered,
    )
    _print_summary(ordered, todo, seconds, cfg.cameras, out)
    return out


def _print_summary(entries, todo, seconds: float, cameras: tuple[str, ...], out: Path) -> None:
    def row(task: str, rows: list[dict]) -> tuple[str, ...]:
        frames = sum(e["frames"] for e in rows)
        mags = [sum(e["mean_magnitude"][c] * e["frames"] for e in rows) / frames for c in cameras]
        return (task, str(len(rows)), str(frames), *(f"{m:.3f}" for m in mags))

    done_frames = sum(e["frames"] for e in entries if e["file"] in {t["file"] for t in todo})
    rate = done_frames * len(cameras) / seconds if seconds > 0 else float("nan")
    print_table(
        f"optical flow in {out}",
        ("task", "episodes", "frames", *(f"mean |flow| {c} (px)" for c in cameras)),
        (row(task, rows) for task, rows in by_task(entries).items()),
        f"computed {done_frames} frames x {len(cameras)} cameras in {seconds:.1f} s "
        f"({rate:.0f} camera frames/s)",
    )
