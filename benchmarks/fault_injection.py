"""Fault injection: kill each long stage with SIGKILL at random moments and resume it, then damage each
kind of artifact and check that the commands reading it refuse it with one line.

    python benchmarks/fault_injection.py WORK [--kills 3] [--seed 0]

Every stage runs as a real `dsdyn` process on a tiny setting (two tasks, debug presets). For each,
an uninterrupted reference run, then `--kills` runs killed after a random share of the reference's
wall time and resumed (with `--resume`, as often as it takes) until they finish; a kill survived is a
resumed run whose outputs equal the reference's: the same episode files (sha256) for generate-demos
and extract-flow, bit-identical weights for train-planner and train-refiner, the same per-episode
rows for eval. Then 64 bytes are flipped in an episode, a flow file, planner weights and refiner
weights, and the weights truncated; each command that reads the artifact must exit 1 with one
`error:` line naming the file, and no traceback. Writes benchmarks/results/fault_injection.json.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "fault_injection.json"
TASKS = "conveyor_pick,dynamic_drop"


def dsdyn(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dsdyn", *args], capture_output=True, text=True, timeout=timeout
    )


def eval_command(planner: Path, out: Path, refiner: Path | None = None, *settings: str) -> list[str]:
    """`dsdyn eval` of the planner (dsdyn with `refiner`, else the planner alone) into `out`."""
    method = ["--method", "dsdyn", "--refiner", str(refiner)] if refiner else ["--method", "dsdyn-no-refiner"]
    return ["eval", *method, "--planner", str(planner), *settings, "--out", str(out)]


def stages(work: Path) -> dict[str, Callable[[Path], list[str]]]:
    """Each long stage's command line for an output folder (its inputs are the reference runs)."""
    return {
        "generate-demos": lambda out: [
            "generate-demos",
            "--task",
            TASKS,
            "--episodes",
            "3",
            "--preset",
            "debug",
            "--out",
            str(out),
        ],
        "extract-flow": lambda out: ["extract-flow", "--in", str(work / "generate-demos"), "--out", str(out)],
        "train-planner": lambda out: [
            "train-planner",
            "--data",
            str(work / "extract-flow"),
            "--preset",
            "debug",
            "--steps",
            "40",
            "--cache-dir",
            str(work / "cache"),
            "--out",
            str(out),
        ],
        "train-refiner": lambda out: [
            "train-refiner",
            "--planner",
            str(work / "train-planner"),
            "--demos",
            str(work / "generate-demos"),
            "--task",
            "conveyor_pick",
            "--preset",
            "debug",
            "--env-steps",
            "60",
            "--delay",
            "1",
            "--execute",
            "3",
            "--out",
            str(out),
        ],
        "eval": lambda out: eval_command(
            work / "train-planner",
            out,
            work / "train-refiner",
            *("--tasks", TASKS, "--episodes", "2", "--delay", "0,2", "--execute", "3"),
        ),
    }


def fingerprint(stage: str, out: Path) -> object:
    """What must not depend on a kill: the stage's outputs, without timings."""
    manifest = json.loads((out / "manifest.json").read_text())
    if stage in ("generate-demos", "extract-flow"):
        return [(e["file"], e["sha256"]) for e in manifest["episodes"]]
    if stage in ("train-planner", "train-refiner"):
        return manifest["outputs"]["model.safetensors"]
    rows = json.loads((out / "results.json").read_text())["episodes"]
    return [(r["key"], r["success"], r["steps"], r["chunks"]) for r in rows]


def killed_run(command: list[str], after_s: float) -> tuple[bool, int]:
    """Start `command`, SIGKILL it after `after_s` (if still running), then resume until it finishes;
    returns (whether the kill landed, how many resumes it took)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "dsdyn", *command], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        proc.wait(timeout=after_s)
        landed = False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        landed = True
    resumes = 0
    out = Path(command[command.index("--out") + 1])
    while not (out / "manifest.json").exists():
        resumes += 1
        done = dsdyn(*command, "--resume")
        if done.returncode != 0:
            raise RuntimeError(f"resume of {' '.join(command)} failed: {done.stderr.strip()[-500:]}")
    return landed, resumes


def one_line_refusal(result: subprocess.CompletedProcess, names: str) -> bool:
    lines = result.stderr.strip().splitlines()
    return (
        result.returncode == 1
        and "Traceback" not in result.stderr
        and bool(lines)
        and lines[-1].startswith("error:")
        and names in lines[-1]
    )


def flip(path: Path, at: float = 0.5, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    data[i : i + n] = bytes(b ^ 0xFF for b in data[i : i + n])
    path.write_bytes(bytes(data))


def corruptions(work: Path) -> dict[str, bool]:
    """Damage a copy of each artifact kind; True where the reading command refused it in one line."""
    caught = {}
    lab = work / "damaged"
    shutil.rmtree(lab, ignore_errors=True)
    for name in ("generate-demos", "extract-flow", "train-planner", "train-refiner"):
        shutil.copytree(work / name, lab / name)
    episode = lab / "generate-demos/conveyor_pick/episode_000001.mcap"
    flip(episode)
    caught["episode: dsdyn info"] = one_line_refusal(
        dsdyn("info", str(lab / "generate-demos")), "episode_000001"
    )
    caught["episode: train-planner --inputs state"] = one_line_refusal(
        dsdyn(
            "train-planner",
            "--inputs",
            "state",
            "--preset",
            "debug",
            "--data",
            str(lab / "generate-demos"),
            "--out",
            str(lab / "p_state"),
        ),
        "episode_000001",
    )
    flow = lab / "extract-flow/dynamic_drop/episode_000000.mcap"
    flip(flow)
    caught["flow: dsdyn info"] = one_line_refusal(dsdyn("info", str(lab / "extract-flow")), "episode_000000")
    weights = lab / "train-planner/model/model.safetensors"
    flip(weights, at=0.7)
    eval_args = ["--tasks", "conveyor_pick", "--episodes", "1", "--delay", "0", "--execute", "3"]
    caught["planner weights: eval"] = one_line_refusal(
        dsdyn(*eval_command(lab / "train-planner", lab / "e1", None, *eval_args)),
        "model.safetensors",
    )
    caught["planner weights: dsdyn info"] = one_line_refusal(
        dsdyn("info", str(lab / "train-planner")), "model.safetensors"
    )
    refiner = lab / "train-refiner/model/model.safetensors"
    flip(refiner, at=0.7)
    caught["refiner weights: eval"] = one_line_refusal(
        dsdyn(*eval_command(work / "train-planner", lab / "e2", lab / "train-refiner", *eval_args)),
        "model.safetensors",
    )
    bare = lab / "bare_planner"
    shutil.copytree(work / "train-planner/model", bare)
    (bare / "model.safetensors").write_bytes((bare / "model.safetensors").read_bytes()[:100])
    caught["truncated weights (no manifest): eval"] = one_line_refusal(
        dsdyn(*eval_command(bare, lab / "e3", None, *eval_args)),
        "model.safetensors",
    )
    return caught


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("--kills", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    report: dict = {"kills": {}, "corruptions": {}}
    for stage, command in stages(work).items():
        ref = work / stage
        start = time.perf_counter()
        if not (ref / "manifest.json").exists():
            done = dsdyn(*command(ref), "--overwrite")
            if done.returncode != 0:
                raise RuntimeError(f"{stage} failed: {done.stderr.strip()[-500:]}")
        wall = time.perf_counter() - start
        want = fingerprint(stage, ref)
        tries = []
        for k in range(args.kills):
            out = work / f"{stage}_killed{k}"
            shutil.rmtree(out, ignore_errors=True)
            after = rng.uniform(0.3, 1.0) * max(wall, 5.0)
            landed, resumes = killed_run(command(out), after)
            tries.append(
                {
                    "kill_after_s": round(after, 2),
                    "landed": landed,
                    "resumes": resumes,
                    "identical": fingerprint(stage, out) == want,
                }
            )
            print(stage, tries[-1], flush=True)
        report["kills"][stage] = {
            "reference_s": round(wall, 1),
            "survived": sum(t["identical"] for t in tries if t["landed"]),
            "landed": sum(t["landed"] for t in tries),
            "tries": tries,
        }
    report["corruptions"] = corruptions(work)
    print(json.dumps(report["corruptions"], indent=2))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    caught = sum(report["corruptions"].values())
    survived = sum(v["survived"] for v in report["kills"].values())
    landed = sum(v["landed"] for v in report["kills"].values())
    print(f"kills survived {survived}/{landed}; corruptions caught {caught}/{len(report['corruptions'])}")


if __name__ == "__main__":
    main()
