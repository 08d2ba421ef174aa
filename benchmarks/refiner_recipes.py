"""The refiner recipe comparison's summary (run by benchmarks/refiner_recipes.sh, after its evals).

Every refiner run is paired with the planner alone on the same episodes (task, seed, delay):
per training seed, its success and paired difference with a 95% interval; per recipe, the mean of
the seeds' differences and the smallest. On the choosing seeds (d = 4) for every recipe; on the
reporting seeds (d = 0..4, never used for choosing) for the final one.

    python benchmarks/refiner_recipes.py WORK [--results benchmarks/results/refiner_recipes]

Also each recipe's training curve, the mean over its seeds (success on the refiner's own evaluation
seeds against environment steps), in learning_curves.png and under "curves" in summary.json, with the
steps RL from scratch took to reach 90% of the residual td3 refiner's peak (None: never).

Writes RESULTS/summary.json, summary.md and learning_curves.png (each whole or not at all).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from dsdyn.dynbench.tasks import TASKS
from dsdyn.io.artifacts import atomic_path, write_json_atomic
from dsdyn.io.reports import paired_difference, rate

RESULTS = Path(__file__).parent / "results" / "refiner_recipes"
RUN = re.compile(r"(?P<recipe>.+)-s(?P<seed>\d+)\.(?P<split>choose|report)$")


def episodes(folder: Path) -> list[dict]:
    return json.loads((folder / "results.json").read_text())["episodes"]


def refiner_timing(work: Path, recipe: str, seed: int) -> dict:
    """The training run's wall time and update time (from its manifest)."""
    manifest = work / f"refiner_{recipe}-s{seed}" / "manifest.json"
    if not manifest.exists():
        return {}
    timing = json.loads(manifest.read_text()).get("timing", {})
    return {k: timing.get(k) for k in ("wall_s", "update_ms", "env_step_ms")}


INPUTS = {"state": "state", "estimate": "images: refiners on the perception's estimates", "images": "pixels"}


def setting(work: Path) -> dict:
    """What the refiners of `work` read, the delay they were trained at and their tasks (the first's)."""
    for config in sorted(work.glob("refiner_*/config.json")):
        c = json.loads(config.read_text())
        return {"inputs": c["model"]["inputs"], "delay": c["delay"], "tasks": c["tasks"]}
    return {"inputs": "state", "delay": 4, "tasks": list(TASKS)}


def summarise(work: Path) -> dict:
    evals = work / "eval"
    out: dict = {"setting": setting(work), "splits": {}}
    for split in ("choose", "report"):
        base_dir = evals / f"planner_{split}"
        if not (base_dir / "results.json").exists():
            continue
        base = episodes(base_dir)
        delays = sorted({r["delay"] for r in base})
        recipes: dict[str, dict] = {}
        for folder in sorted(evals.iterdir()):
            m = RUN.match(folder.name)
            if not m or m["split"] != split or not (folder / "results.json").exists():
                continue
            rows = episodes(folder)
            seed = int(m["seed"])
            run = {
                "seed": seed,
                "success": rate(rows),
                "paired": paired_difference(rows, base),
                "per_delay": {
                    str(d): {
                        "success": rate([r for r in rows if r["delay"] == d]),
                        **paired_difference(rows, base, d),
                    }
                    for d in delays
                },
                "per_task": {
                    t: paired_difference(
                        [r for r in rows if r["task"] == t], [r for r in base if r["task"] == t]
                    )
                    for t in dict.fromkeys(r["task"] for r in rows)
                },
                **refiner_timing(work, m["recipe"], seed),
            }
            recipes.setdefault(m["recipe"], {"runs": []})["runs"].append(run)
        for rec in recipes.values():
            diffs = [r["paired"]["mean"] for r in rec["runs"]]
            rec["mean_paired"] = sum(diffs) / len(diffs)
            rec["min_paired"] = min(diffs)
            rec["seeds_above_zero"] = sum(r["paired"]["ci95"][0] > 0 for r in rec["runs"])
            rec["mean_per_delay"] = {
                str(d): sum(r["per_delay"][str(d)]["mean"] for r in rec["runs"]) / len(rec["runs"])
                for d in delays
            }
        out["splits"][split] = {
            "planner_alone": {
                "success": rate(base),
                "per_delay": {str(d): rate([r for r in base if r["delay"] == d]) for d in delays},
            },
            "delays": delays,
            # paired episodes a task and delay (the planner alone may have run more seeds than a refiner)
            "trials_per_task": min(
                [r["paired"]["pairs"] for rec in recipes.values() for r in rec["runs"]] or [len(base)]
            )
            // max(1, len({r["task"] for r in base}) * len(delays)),
            "recipes": recipes,
        }
    return out


def curves(work: Path) -> dict:
    """Per recipe, the mean training curve over its finished seeds (points where every seed has one)."""
    runs: dict[str, list[list[dict]]] = {}
    for folder in sorted(work.glob("refiner_*-s*")):
        m = re.match(r"refiner_(?P<recipe>.+)-s\d+$", folder.name)
        if not m or not (folder / "manifest.json").exists():
            continue
        rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines() if line]
        runs.setdefault(m["recipe"], []).append([r for r in rows if "success_rate" in r])
    out = {}
    for recipe, seeds in runs.items():
        n = min(len(rows) for rows in seeds)
        out[recipe] = {
            "seeds": len(seeds),
            "env_steps": [sum(rows[i]["env_steps"] for rows in seeds) / len(seeds) for i in range(n)],
            "success": [sum(rows[i]["success_rate"] for rows in seeds) / len(seeds) for i in range(n)],
            "per_seed": [[rows[i]["success_rate"] for i in range(n)] for rows in seeds],
        }
    if "td3" in out and "scratch" in out:
        goal = 0.9 * max(out["td3"]["success"])
        reached = [x for x, y in zip(out["scratch"]["env_steps"], out["scratch"]["success"]) if y >= goal]
        out["scratch_vs_td3"] = {
            "td3_peak": max(out["td3"]["success"]),
            "goal": goal,
            "scratch_steps_to_goal": reached[0] if reached else None,
            "scratch_peak": max(out["scratch"]["success"]),
        }
    return out


def plot_curves(found: dict, png: Path) -> None:
    from dsdyn.io.plots import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(6.5, 3.6))
    for recipe, c in found.items():
        if recipe == "scratch_vs_td3":
            continue
        ax.plot(c["env_steps"], c["success"], "o-", ms=3, label=f"{recipe} (mean of {c['seeds']})")
    ax.set(xlabel="environment steps", ylabel="success, refiner's evaluation seeds", ylim=(-0.05, 1.05))
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    save_figure(fig, png)


def pts(x: float) -> str:
    return f"{100 * x:+.1f}"


def markdown(summary: dict) -> str:
    where = summary.get("setting") or {"inputs": "state", "delay": 4, "tasks": list(TASKS)}
    tasks = "all nine tasks" if len(where["tasks"]) == len(TASKS) else ", ".join(where["tasks"])
    lines = [
        f"# Refiner recipes on {INPUTS[where['inputs']]} (d = {where['delay']} training, {tasks})",
        "",
        "Each refiner paired with the planner alone on the same episodes; points of success, 95% interval.",
        "Written by benchmarks/refiner_recipes.py from the eval runs; nothing here is edited by hand.",
    ]
    for split, s in summary["splits"].items():
        title = (
            "choosing seeds (eval --seed CHOOSE)"
            if split == "choose"
            else "reporting seeds (never used for choosing)"
        )
        base = s["planner_alone"]["success"]["success"]
        lines += [
            "",
            f"## {title}: delays {', '.join(map(str, s['delays']))}, "
            f"{s['trials_per_task']} paired trials a task and delay",
            "",
            f"Planner alone: {100 * base:.1f}%.",
            "",
            "| recipe | seed | success | paired vs planner alone | "
            + " | ".join(f"d = {d}" for d in s["delays"])
            + " | train wall s |",
            "|---|---|---|---|" + "---|" * len(s["delays"]) + "---|",
        ]
        for name, rec in s["recipes"].items():
            for r in sorted(rec["runs"], key=lambda r: r["seed"]):
                p = r["paired"]
                cells = " | ".join(pts(r["per_delay"][str(d)]["mean"]) for d in s["delays"])
                wall = f"{r['wall_s']:.0f}" if r.get("wall_s") else "-"
                lines.append(
                    f"| {name} | {r['seed']} | {100 * r['success']['success']:.1f} | {pts(p['mean'])} "
                    f"[{pts(p['ci95'][0])}, {pts(p['ci95'][1])}] | {cells} | {wall} |"
                )
            cells = " | ".join(pts(rec["mean_per_delay"][str(d)]) for d in s["delays"])
            lines.append(
                f"| **{name}** | mean of {len(rec['runs'])} | | **{pts(rec['mean_paired'])}** (min "
                f"{pts(rec['min_paired'])}, {rec['seeds_above_zero']} above zero) | {cells} | |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work", type=Path)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    summary = summarise(args.work)
    summary["curves"] = curves(args.work)
    args.results.mkdir(parents=True, exist_ok=True)
    plot_curves(summary["curves"], args.results / "learning_curves.png")
    write_json_atomic(args.results / "summary.json", summary)
    text = markdown(summary)
    with atomic_path(args.results / "summary.md") as tmp:
        tmp.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
