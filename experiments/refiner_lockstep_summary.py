"""The summary of experiments/refiner_lockstep.sh over the runs finished so far: each refiner's success
as `dsdyn`, its training time, and per training seed --lockstep 10 against 1, paired episode by episode.

    python experiments/refiner_lockstep_summary.py WORK/lockstep_study COMMAND

Writes experiments/results/refiner_lockstep.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from dsdyn.io.reports import paired_difference


def main() -> None:
    out, command = Path(sys.argv[1]), sys.argv[2]
    runs = {}
    for results in sorted(out.glob("eval_l*_s*/results.json")):
        name = results.parent.name.removeprefix("eval_")
        lockstep, seed = (int(x[1:]) for x in name.split("_"))
        manifest = json.loads((out / f"refiner_{name}" / "manifest.json").read_text())
        seconds = out / f"refiner_{name}.seconds"
        episodes = json.loads(results.read_text())["episodes"]
        runs[name] = {
            "lockstep": lockstep,
            "seed": seed,
            "episodes": episodes,
            "success": float(np.mean([r["success"] for r in episodes])),
            "command_seconds": int(seconds.read_text()) if seconds.is_file() else None,
            "timing": manifest["timing"],
            "env_steps": manifest["final"].get("env_steps"),
        }
    paired = {}
    for seed in sorted({r["seed"] for r in runs.values()}):
        a, b = runs.get(f"l10_s{seed}"), runs.get(f"l1_s{seed}")
        if a and b:
            key = lambda r: (r["task"], r["seed"], r["delay"])  # noqa: E731
            same = {key(r): r["success"] for r in b["episodes"]}
            paired[f"seed{seed}"] = {
                "lockstep10_minus_1": paired_difference(a["episodes"], b["episodes"]),
                "same_outcome": sum(same[key(r)] == r["success"] for r in a["episodes"]),
                "wall_s": {"lockstep10": a["timing"]["wall_s"], "lockstep1": b["timing"]["wall_s"]},
            }
    means = {}
    for n in (1, 10):
        seeds = [r["success"] for r in runs.values() if r["lockstep"] == n]
        means[f"lockstep{n}"] = {"seeds": len(seeds), "success": float(np.mean(seeds)) if seeds else None}
    result = {
        "command": command,
        "machine": "2 CPU cores, no GPU",
        "mean_success_over_seeds": means,
        "paired_by_seed": paired,
        "runs": {k: {f: v for f, v in r.items() if f != "episodes"} for k, r in runs.items()},
    }
    path = Path("experiments/results/refiner_lockstep.json")
    path.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("mean_success_over_seeds", "paired_by_seed")}, indent=1))


if __name__ == "__main__":
    main()
