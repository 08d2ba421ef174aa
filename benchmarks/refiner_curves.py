"""Learning curves of refiner runs on one plot, and their timings, as JSON.

    python benchmarks/refiner_curves.py OUT_DIR RUN [RUN ...]

Each RUN is a train-refiner output folder; writes OUT_DIR/curves.png and OUT_DIR/refiner_runs.json
(per run: mode, tasks, the evaluation curve, time per update and per environment step, wall time).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main() -> None:
    out, runs = Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]]
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for run in runs:
        manifest = json.loads((run / "manifest.json").read_text())
        cfg = manifest["config"]
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line]
        rows = [r for r in rows if "success_rate" in r]
        # SFT on the demonstrations alone takes no environment step: its curve counts updates
        offline = cfg["mode"] == "sft" and not cfg.get("expert_labels")
        x = "updates" if offline else "env_steps"
        summary[run.name] = {
            "mode": cfg["mode"],
            "tasks": cfg["tasks"],
            "delay": cfg["delay"],
            "x": x,
            "curve": [
                {
                    k: r.get(k)
                    for k in (x, "success_rate", "residual_under_80", "residual_under_95", "residual_mean")
                }
                for r in rows
            ],
            "timing": manifest["timing"],
            "final": {k: v for k, v in manifest["final"].items() if not isinstance(v, dict)},
        }
        if x == "env_steps":
            ax.plot(
                [r[x] for r in rows],
                [r["success_rate"] for r in rows],
                "o-",
                label=f"{run.name} ({cfg['mode']})",
            )
    ax.set(xlabel="environment steps", ylabel="evaluation success rate", ylim=(-0.05, 1.05))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=90)
    plt.close(fig)
    (out / "refiner_runs.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        json.dumps({k: {"final": v["final"].get("success_rate"), **v["timing"]} for k, v in summary.items()})
    )


if __name__ == "__main__":
    main()
