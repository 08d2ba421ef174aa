"""profile: the latency of every module of the runtime, as the paper's module table reports it.

A DynBench episode runs for `iters` control steps; on each step the loop does what deploy's fast and
slow streams do, through the same code (`DynBenchEnv`, `PlannerInputs` for the live flow and the roll-forward,
`PandaKinematics`, `PlannerPolicy.infer`, `RefinerPolicy.residual`), timing each part. The planner runs on
every step so each module gets `iters` samples; the arm executes the planned chunks so the scene is
the one a policy sees. Writes profile.json, profile.md and profile.png.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from rich.console import Console

from dsdyn.configs.evaluate import EVAL_SEED_BASE
from dsdyn.configs.profile import RUN_OPTIONS, ProfileConfig
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.spec import CONTROL_HZ
from dsdyn.dynbench.tasks import resolve_tasks
from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import (
    begin_output,
    sha256_file,
    write_json_atomic,
    write_manifest,
)
from dsdyn.io.checkpoints import load_planner, load_refiner, planner_folder
from dsdyn.io.plots import pyplot, save_figure
from dsdyn.models.policy import PlannerPolicy, RefinerPolicy
from dsdyn.runtime.live_flow import PlannerInputs
from dsdyn.runtime.rollout import PandaKinematics

MODULES = {
    "camera_capture": "render both 64x64 cameras (DynBench's fast profile)",
    "preprocess": "planner input tensors (images, state, tokens)",
    "optical_flow": "live flow, both cameras (the checkpoint's backend and stride)",
    "polar_mapping": "flow to the polar RGB image",
    "rgb_encoder": "E_rgb over both cameras",
    "flow_encoder": "E_motion over both cameras",
    "prefix": "prefix transformer (once per chunk)",
    "action_decoding": "all Euler steps of the action expert",
    "euler_step": "one Euler step",
    "kinematics_rollout": "state rolled through the buffered actions + TCP forward kinematics",
    "planner_total": "PlannerPolicy.infer, end to end",
    "planner_path": "optical flow + rollout + planner total: what the latency d is made of",
    "refiner_total": "RefinerPolicy.residual, end to end (resize, or the perception's estimate, included)",
    "control_step": "DynBench step: 17 physics substeps and both camera renders",
}
INFER_PARTS = {
    "preprocess": "preprocess",
    "polar_mapping": "flow_image",
    "rgb_encoder": "rgb_encoder",
    "flow_encoder": "flow_encoder",
    "prefix": "prefix",
    "action_decoding": "decode",
    "euler_step": "euler_step_mean",
    "planner_total": "total",
}


@contextmanager
def _timer(samples: dict[str, list[float]], name: str, record: bool):
    start = time.perf_counter()
    yield
    if record:
        samples.setdefault(name, []).append((time.perf_counter() - start) * 1e3)


def run(cfg: ProfileConfig) -> Path:
    """Profile; returns the output folder."""
    tasks = resolve_tasks(cfg.task)
    if len(tasks) != 1:
        raise DsdynError("profile runs one task; give one --task")
    task = tasks[0]
    if cfg.iters < 1 or cfg.threads < 1:
        raise DsdynError("--iters and --threads must be positive")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise DsdynError("--device cuda asked for, but torch sees no GPU; use --device cpu")
    model, normalizer = load_planner(cfg.planner, cfg.device)  # bad checkpoints fail before any output
    refiner = None
    if cfg.refiner:  # one on estimates runs the planner's perception each step: timed as its part
        refining = load_refiner(cfg.refiner, cfg.device)[0]
        perception = None
        if refining.cfg.inputs == "estimate":
            perception = PlannerPolicy(model, normalizer, device=cfg.device).estimate_objects
        refiner = RefinerPolicy(refining, cfg.device, perception=perception)
    out = Path(cfg.out)
    settings = begin_output(out, cfg, run_options=RUN_OPTIONS, what="profile")
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(cfg.threads)
    try:
        samples = _measure(
            cfg, task, PlannerPolicy(model, normalizer, device=cfg.device, seed=cfg.seed), refiner
        )
    finally:
        torch.set_num_threads(threads)
    samples["planner_path"] = [
        a + b + c
        for a, b, c in zip(samples["optical_flow"], samples["kinematics_rollout"], samples["planner_total"])
    ]
    stats = {name: _stats(samples[name]) for name in MODULES if name in samples}
    period = 1e3 / CONTROL_HZ
    derived = {
        "control_period_ms": period,
        "planner_delay_steps": math.ceil(stats["planner_path"]["p90"] / period),
        "refiner_headroom_ms": period - stats["refiner_total"]["p99"] if "refiner_total" in stats else None,
        "fast_loop_ms_median": sum(
            stats[m]["median"] for m in ("camera_capture", "optical_flow", "refiner_total") if m in stats
        ),
    }
    report = {"schema": "dsdyn.profile/1", "task": task, "device": cfg.device, "threads": cfg.threads}
    report.update(modules=stats, derived=derived)
    write_json_atomic(out / "profile.json", report)
    _markdown(report, out / "profile.md")
    _plot(stats, out / "profile.png")
    inputs = {"planner": sha256_file(planner_folder(cfg.planner) / "model.safetensors")}
    if cfg.refiner:
        inputs["refiner"] = sha256_file(planner_folder(cfg.refiner) / "model.safetensors")
    write_manifest(out, "dsdyn.profile-run/1", "profile", settings, cfg.seed, inputs=inputs)
    Console().print((out / "profile.md").read_text())
    return out


def _measure(
    cfg: ProfileConfig, task: str, policy: PlannerPolicy, refiner: RefinerPolicy | None
) -> dict[str, list[float]]:
    pcfg = policy.cfg
    env = DynBenchEnv(task, image_size=pcfg.image_size, cameras=pcfg.cameras)  # none on state
    inputs = PlannerInputs(pcfg)  # the motion stream and roll-forward as eval and deploy prepare them
    kinematics = PandaKinematics()
    samples: dict[str, list[float]] = {}
    episode = 0
    obs, _ = env.reset(seed=EVAL_SEED_BASE + cfg.seed)
    chunk = np.zeros((1, 8), np.float32)
    execute = min(5, pcfg.horizon)
    for i in range(cfg.warmup + cfg.iters):
        rec = i >= cfg.warmup
        with _timer(samples, "camera_capture", rec):
            for cam in env.cameras:
                env.render_camera(cam)
        with _timer(samples, "optical_flow", rec):
            observed = inputs.observe(obs)
        with _timer(samples, "kinematics_rollout", rec):
            planner_obs = PlannerInputs.for_planner(observed, chunk[: cfg.delay])
            kinematics.tcp(planner_obs["qtarget"])
        result = policy.infer(planner_obs)
        if rec:
            for name, part in INFER_PARTS.items():
                if part in result["timing_ms"]:
                    samples.setdefault(name, []).append(result["timing_ms"][part])
        if i % execute == 0:  # execute chunks as a runtime with K = min(5, H) would
            chunk = result["actions"]
        action = chunk[i % execute].copy()
        if refiner is not None:
            with _timer(samples, "refiner_total", rec):
                action = action + refiner.residual(observed, action)
        with _timer(samples, "control_step", rec):
            obs, _, terminated, truncated, _ = env.step(
                np.clip(action, env.action_space.low, env.action_space.high)
            )
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=EVAL_SEED_BASE + cfg.seed + episode)
            inputs.reset()
    env.close()
    return samples


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values)
    return {
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "p99": float(np.percentile(v, 99)),
        "mean": float(v.mean()),
        "n": len(v),
    }


def _markdown(report: dict[str, Any], path: Path) -> None:
    lines = [
        f"# Module latency ({report['device']}, {report['threads']} thread(s), task {report['task']})",
        "",
        "| module | median ms | p90 ms | p99 ms | what |",
        "|---|---:|---:|---:|---|",
    ]
    for name, s in report["modules"].items():
        lines.append(f"| {name} | {s['median']:.2f} | {s['p90']:.2f} | {s['p99']:.2f} | {MODULES[name]} |")
    d = report["derived"]
    lines += [
        "",
        f"- planner latency in control steps at {CONTROL_HZ} Hz (p90 of the planner path): "
        f"**d = {d['planner_delay_steps']}**",
        f"- fast loop (capture + flow + refiner, medians): {d['fast_loop_ms_median']:.1f} ms "
        f"of a {d['control_period_ms']:.1f} ms period",
    ]
    if d["refiner_headroom_ms"] is not None:
        lines.append(
            f"- refiner headroom inside the period (period - refiner p99): {d['refiner_headroom_ms']:.1f} ms"
        )
    path.write_text("\n".join(lines) + "\n")


def _plot(stats: dict[str, dict[str, float]], png: Path) -> None:
    names = list(stats)
    fig, ax = pyplot().subplots(figsize=(7, 0.32 * len(names) + 1))
    y = np.arange(len(names))
    ax.barh(y, [stats[n]["median"] for n in names], color="C0", label="median")
    ax.errorbar(
        [stats[n]["median"] for n in names],
        y,
        xerr=[[0] * len(names), [stats[n]["p99"] - stats[n]["median"] for n in names]],
        fmt="none",
        ecolor="k",
        capsize=2,
        label="to p99",
    )
    ax.axvline(1e3 / CONTROL_HZ, color="C3", ls="--", label="30 Hz period")
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.set(xlabel="ms")
    ax.legend(fontsize=7)
    save_figure(fig, png)
