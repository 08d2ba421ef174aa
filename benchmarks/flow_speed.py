"""Optical flow: speed of extract-flow against the raw OpenCV call, and accuracy against simulator
ground truth, per backend and task.

    python benchmarks/flow_speed.py [--episodes 2] [--skip-accuracy]

Speed: a small dataset is recorded, then `extract-flow` runs over it; its camera frames per second
(everything: decoding PNGs, flow, polar previews, writing MCAP) are compared with the bare OpenCV
flow calls on the same grey frames in the same run. Accuracy: expert episodes of every task are
rendered with depth and segmentation; true flow (dsdyn.dynbench.flow_truth) is compared with each
backend's on the moving target's pixels and on the static background, front camera.
Saves benchmarks/results/flow_speed.json and benchmarks/results/flow_accuracy.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import dsdyn
from dsdyn.configs.extract_flow import ExtractFlowConfig
from dsdyn.configs.generate_demos import GenerateDemosConfig
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.flow_truth import FlowTruth, flow_errors
from dsdyn.dynbench.tasks import TASKS
from dsdyn.flow import FlowSpec, make_flow
from dsdyn.io import read_episode
from dsdyn.io.artifacts import sha256_file
from dsdyn.io.episodes import read_frames
from dsdyn.io.flow_episodes import preview_images, write_flow_episode
from dsdyn.stages import extract_flow, generate_demos

RESULTS = Path(__file__).parent / "results"
BACKENDS = [("dis", "ultrafast"), ("dis", "fast"), ("dis", "medium"), ("farneback", "medium")]


def speed(episodes: int) -> dict:
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        demos = generate_demos.run(
            GenerateDemosConfig(
                out=Path(tmp) / "demos",
                episodes=episodes,
                tasks=("conveyor_pick", "rolling_ball", "dynamic_drop"),
            )
        )
        clips = [read_episode(p) for p in sorted(demos.rglob("*.mcap"))]
        for method, quality in BACKENDS:
            spec = FlowSpec(method, quality)
            backend = make_flow(spec)
            grays = [
                [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in ep.images[cam]]
                for ep in clips
                for cam in ("front", "wrist")
            ]
            start = time.perf_counter()
            pairs = 0
            for seq in grays:
                for t in range(spec.stride, len(seq)):
                    backend.flow_gray(seq[t - spec.stride], seq[t])
                    pairs += 1
            raw = time.perf_counter() - start
            frames = sum(len(seq) for seq in grays)
            cfg = ExtractFlowConfig(input=demos, out=Path(tmp) / f"flow_{method}_{quality}", flow=spec)
            start = time.perf_counter()
            extract_flow.run(cfg)
            stage = time.perf_counter() - start
            key = f"{method}-{quality}"
            # Both rates count the same frame pairs (the first `stride` frames of a clip have none).
            rows[key] = {
                "camera_frames": frames,
                "frame_pairs": pairs,
                "raw_opencv_frames_per_s": pairs / raw,
                "extract_flow_frames_per_s": pairs / stage,
                "ratio_to_raw": raw / stage,
            }
            print(
                f"{key:18s} raw OpenCV {pairs / raw:8.0f} frames/s   "
                f"extract-flow {pairs / stage:7.0f} frames/s   ratio {raw / stage:.2f}",
                flush=True,
            )
            rows[key]["parts_s"] = parts(sorted(demos.rglob("*.mcap")), spec, Path(tmp) / f"parts_{key}")
            rows[key]["parts_s"]["bare_opencv_flow"] = raw
            rows[key]["parts_s"]["stage_total_threaded"] = stage
    return rows


def parts(sources: list[Path], spec: FlowSpec, out: Path) -> dict[str, float]:
    """Seconds of each part of `extract_flow.flow_episode` over the same episodes, one thread:
    what the stage spends beside the bare OpenCV calls."""
    cams = ("front", "wrist")
    seconds = dict.fromkeys(
        ("decode_png", "flow_with_grey_conversion", "preview_jpeg", "write_mcap", "sha256"), 0.0
    )
    out.mkdir(parents=True)
    for i, src in enumerate(sources):
        t0 = time.perf_counter()
        images = read_frames(src, cams)
        t1 = time.perf_counter()
        backend = make_flow(spec)
        flows = {c: backend.sequence(images[c]) for c in cams}
        t2 = time.perf_counter()
        previews = {c: preview_images(flows[c], spec.max_speed) for c in cams}
        t3 = time.perf_counter()
        dest = out / f"{i}.mcap"
        write_flow_episode(dest, {"cameras": list(cams)}, flows, previews, {"frames": len(images["front"])})
        t4 = time.perf_counter()
        sha256_file(dest)
        t5 = time.perf_counter()
        for name, (a, b) in zip(seconds, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5))):
            seconds[name] += b - a
    return seconds


def accuracy(episodes: int, strides=(1, 2, 4, 8), camera: str = "front") -> dict:
    table: dict = {}
    for task in TASKS:
        env = DynBenchEnv(task, image_size=64)
        truth = FlowTruth(env.model, camera, 64, env._scene_option)
        moving = env.sim.geoms_of(env.task.moving)
        static = frozenset(np.flatnonzero(env.model.geom_bodyid == 0).tolist())
        stats: dict = {}
        for seed in range(episodes):
            obs, _ = env.reset(seed=seed)
            expert = env.expert()
            frames, snaps = [obs[camera]], [truth.snapshot(env.sim.data)]
            while True:
                obs, _, terminated, truncated, _ = env.step(env.expert_action(expert))
                frames.append(obs[camera])
                snaps.append(truth.snapshot(env.sim.data))
                if terminated or truncated:
                    break
            for k in strides:
                for t in range(k, len(frames)):
                    gt, valid = truth.flow(snaps[t - k], snaps[t])
                    on_target = valid & np.isin(snaps[t - k].geom, list(moving))
                    on_static = valid & np.isin(snaps[t - k].geom, list(static))
                    if on_target.sum() < 3:
                        continue
                    true_mag = float(np.linalg.norm(gt[on_target], axis=-1).mean())
                    for method, quality in BACKENDS:
                        est = make_flow(FlowSpec(method, quality, k))(frames[t - k], frames[t])
                        cell = stats.setdefault(
                            f"{method}-{quality}/stride{k}", {"target": [], "background": [], "true_px": []}
                        )
                        cell["target"].append(flow_errors(est, gt, on_target))
                        cell["background"].append(flow_errors(est, gt, on_static))
                        cell["true_px"].append(true_mag)
        truth.close()
        env.close()
        table[task] = {key: _summarise(cell) for key, cell in stats.items()}
    overall = {}
    for key in next(iter(table.values())):
        rows = [table[t][key] for t in table if key in table[t]]
        overall[key] = {m: float(np.mean([r[m] for r in rows])) for m in rows[0]}
    return {"camera": camera, "episodes_per_task": episodes, "overall": overall, "tasks": table}


def _summarise(cell: dict) -> dict:
    return {
        "target_epe_px": float(np.mean([e["epe"] for e in cell["target"]])),
        "target_angular_deg": float(np.mean([e["angular_deg"] for e in cell["target"]])),
        "background_epe_px": float(np.nanmean([e["epe"] for e in cell["background"]])),
        "target_true_px": float(np.mean(cell["true_px"])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--skip-accuracy", action="store_true")
    args = parser.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = speed(args.episodes)
    (RESULTS / "flow_speed.json").write_text(
        json.dumps({"dsdyn": dsdyn.__version__, "backends": rows}, indent=2)
    )
    if args.skip_accuracy:
        return
    acc = accuracy(args.episodes)
    print(f"\n{'backend/stride':28s} {'true px':>8s} {'EPE target':>11s} {'AE target':>10s} {'EPE bg':>8s}")
    for key, r in acc["overall"].items():
        print(
            f"{key:28s} {r['target_true_px']:8.2f} {r['target_epe_px']:11.3f} {r['target_angular_deg']:10.1f}"
            f" {r['background_epe_px']:8.3f}"
        )
    (RESULTS / "flow_accuracy.json").write_text(json.dumps({"dsdyn": dsdyn.__version__, **acc}, indent=2))
    print(f"saved {RESULTS / 'flow_speed.json'} and {RESULTS / 'flow_accuracy.json'}")


if __name__ == "__main__":
    main()
