"""The residual refiner against RL from scratch: learning curves over several training seeds.

    python benchmarks/refiner_vs_scratch.py [--refiner RUNS_JSON:PREFIX] [--scratch RUNS_JSON:PREFIX]
        [--results benchmarks/results/refiner_vs_scratch]

Reads the refiner_runs.json that benchmarks/refiner_curves.py writes (benchmarks/refiner_recipes.sh
does at its end), takes the runs whose name starts with PREFIX (one a training seed), and writes
RESULTS/summary.json, summary.md and curves.png: success against environment steps for each seed and
their mean (points of the same index averaged), each recipe's peak, the environment steps at which each
mean curve first reaches 90% of the refiner's peak (or that it never does), and the budget ratio.
The defaults are the committed state runs: the default recipe (DAgger, 40000 steps, three seeds) and
RL from scratch (TD3, 100000 steps, three seeds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT_REFINER = "benchmarks/results/refiner_dagger/refiner_runs.json:refiner_dagger-all-s"
DEFAULT_SCRATCH = "benchmarks/results/refiner_recipes/refiner_runs.json:refiner_scratch-s"


def seeds(spec: str) -> dict[str, list[tuple[int, float]]]:
    """The curves (env steps, success) of the runs of RUNS_JSON whose names start with PREFIX."""
    path, _, prefix = spec.rpartition(":")
    runs = json.loads(Path(path).read_text())
    curves = {}
    for name, run in runs.items():
        if not name.startswith(prefix):
            continue
        if run["x"] != "env_steps":
            raise SystemExit(f"{path}: {name} counts {run['x']}, not environment steps (an offline run)")
        curves[name] = [(p["env_steps"], p["success_rate"]) for p in run["curve"]]
    if not curves:
        raise SystemExit(f"{path}: no run starts with {prefix!r}")
    return curves


def mean_curve(curves: dict[str, list[tuple[int, float]]]) -> list[tuple[float, float]]:
    """The seeds' curves averaged point by point (their evaluations fall at the same nominal steps)."""
    n = min(len(c) for c in curves.values())
    return [
        (
            sum(c[i][0] for c in curves.values()) / len(curves),
            sum(c[i][1] for c in curves.values()) / len(curves),
        )
        for i in range(n)
    ]


def first_reaching(curve: list[tuple[float, float]], level: float) -> float | None:
    return next((x for x, y in curve if y >= level), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--refiner", default=DEFAULT_REFINER)
    parser.add_argument("--scratch", default=DEFAULT_SCRATCH)
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results/refiner_vs_scratch"))
    args = parser.parse_args()

    recipes = {"refiner": seeds(args.refiner), "scratch": seeds(args.scratch)}
    means = {k: mean_curve(v) for k, v in recipes.items()}
    peak = max(y for _, y in means["refiner"])
    summary = {
        "sources": {"refiner": args.refiner, "scratch": args.scratch},
        "target": 0.9 * peak,
        "recipes": {
            k: {
                "seeds": {name: c for name, c in recipes[k].items()},
                "mean": means[k],
                "budget_env_steps": means[k][-1][0],
                "start": means[k][0][1],
                "peak": max(y for _, y in means[k]),
                "peak_per_seed": {name: max(y for _, y in c) for name, c in recipes[k].items()},
                "env_steps_to_target": first_reaching(means[k], 0.9 * peak),
            }
            for k in recipes
        },
    }
    r, s = summary["recipes"]["refiner"], summary["recipes"]["scratch"]
    summary["budget_ratio"] = s["budget_env_steps"] / r["budget_env_steps"]
    # the refiner's curve where scratch has had five times its steps (the bar the paper's claim sets)
    fifth = [(x, y) for x, y in means["refiner"] if x <= s["budget_env_steps"] / 5]
    summary["refiner_at_a_fifth_of_scratch"] = fifth[-1] if fifth else None
    summary["speedup_to_target"] = (
        s["env_steps_to_target"] / max(r["env_steps_to_target"], 1) if s["env_steps_to_target"] else None
    )
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (args.results / "summary.md").write_text(report(summary))
    plot(summary, args.results / "curves.png")
    print(report(summary))


def report(summary: dict) -> str:
    lines = [
        "# The residual refiner against RL from scratch",
        "",
        "Success (the training run's own evaluations) against environment steps, each recipe's training",
        "seeds and their mean. Written by benchmarks/refiner_vs_scratch.py from the runs' refiner_runs.json.",
        "",
        "| recipe | seeds | budget (env steps) | start | peak of the mean (per seed) | env steps to "
        f"{100 * summary['target']:.0f}% (90% of the refiner's peak) |",
        "|---|---|---|---|---|---|",
    ]
    s = summary["recipes"]["scratch"]
    for k, r in summary["recipes"].items():
        per_seed = ", ".join(f"{100 * v:.0f}" for v in r["peak_per_seed"].values())
        reach = "never" if r["env_steps_to_target"] is None else f"{r['env_steps_to_target']:.0f}"
        lines.append(
            f"| {k} | {len(r['seeds'])} | {r['budget_env_steps']:.0f} | {100 * r['start']:.0f}% "
            f"| {100 * r['peak']:.0f}% ({per_seed}) | {reach} |"
        )
    lines += ["", f"Scratch's budget is {summary['budget_ratio']:.1f}x the refiner's. "]
    if summary["speedup_to_target"] is None:
        lines[-1] += "Scratch never reaches 90% of the refiner's peak within it."
    else:
        lines[-1] += f"The refiner reaches 90% of its peak {summary['speedup_to_target']:.1f}x sooner."
    if summary["refiner_at_a_fifth_of_scratch"]:
        x, y = summary["refiner_at_a_fifth_of_scratch"]
        lines += [
            "",
            f"At {x:.0f} environment steps (a fifth of scratch's budget) the refiner's mean is "
            f"{100 * y:.0f}%, scratch's peak in five times that {100 * s['peak']:.0f}%.",
        ]
    lines += ["", f"Sources: {summary['sources']['refiner']}, {summary['sources']['scratch']}.", ""]
    return "\n".join(lines)


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for (k, r), color in zip(summary["recipes"].items(), ("tab:blue", "tab:red")):
        for c in r["seeds"].values():
            ax.plot(*zip(*c), color=color, alpha=0.3, lw=1)
        ax.plot(*zip(*r["mean"]), "o-", color=color, lw=2, ms=3, label=f"{k} (mean of {len(r['seeds'])})")
    ax.axhline(summary["target"], color="grey", ls=":", lw=1, label="90% of the refiner's peak")
    ax.set(xlabel="environment steps", ylabel="success", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
