"""Pair benchmarks/motion_certificate.sh's runs: per DynBench version, the state planner that reads the
objects' velocities against the same planner blind to them, per training seed and pooled.

    python benchmarks/motion_certificate.py WORK [--results benchmarks/results/motion_certificate]

Writes results.json (per version: each seed's and the pooled paired difference, overall, per delay and
per task, with both planners' success) and report.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import dsdyn
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.reports import paired_difference, rate, run_episodes


def tagged(rows: list[dict], seed: str) -> list[dict]:
    """Rows of one training seed, their task tagged with it, so pooling keeps the seeds' pairs apart."""
    return [r | {"task": f"{r['task']}@{seed}"} for r in rows]


def points(d: dict) -> list[float]:
    """A paired difference as [mean, low, high] in points."""
    return [round(100 * x, 1) for x in (d["mean"], *d["ci95"])]


def interval(p: list[float]) -> str:
    """[mean, low, high] as +m.m [+l.l, +h.h]."""
    return f"{p[0]:+.1f} [{p[1]:+.1f}, {p[2]:+.1f}]"


def version_summary(folder: Path) -> dict:
    seeds = sorted(p.name.removeprefix("eval_seeing_") for p in folder.glob("eval_seeing_s*"))
    seeds = [s for s in seeds if (folder / f"eval_blind_{s}" / "results.json").exists()]
    if not seeds:
        raise SystemExit(f"{folder} holds no finished pair of runs")
    runs = {s: {p: run_episodes(folder / f"eval_{p}_{s}") for p in ("seeing", "blind")} for s in seeds}
    seeing = [r for s in seeds for r in tagged(runs[s]["seeing"], s)]
    blind = [r for s in seeds for r in tagged(runs[s]["blind"], s)]
    delays = sorted({r["delay"] for r in seeing})
    tasks = list(dict.fromkeys(r["task"].split("@")[0] for r in seeing))
    split = json.loads((folder / f"eval_seeing_{seeds[0]}" / "results.json").read_text()).get("split", "dev")

    def per_task(task: str) -> dict:
        a = [r for r in seeing if r["task"].startswith(task + "@")]
        b = [r for r in blind if r["task"].startswith(task + "@")]
        return {
            "seeing": rate(a)["success"],
            "blind": rate(b)["success"],
            "paired": points(paired_difference(a, b)),
        }

    return {
        "split": split,
        "training_seeds": seeds,
        "pairs": len(seeing),
        "seeing": rate(seeing)["success"],
        "blind": rate(blind)["success"],
        "paired": points(paired_difference(seeing, blind)),
        "per_seed": {s: points(paired_difference(runs[s]["seeing"], runs[s]["blind"])) for s in seeds},
        "per_delay": {str(d): points(paired_difference(seeing, blind, delay=d)) for d in delays},
        "per_task": {t: per_task(t) for t in tasks},
    }


def report(results: dict) -> str:
    lines = [
        "# Does DynBench need motion? The state planner with and without the objects' velocities",
        "",
        "`benchmarks/motion_certificate.sh`: the planner alone, paired episodes; points are seeing minus",
        "blind with a 95% interval.",
        "",
        "| version | split | seeds | pairs | with velocities | blind | paired | per seed | per delay |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v, r in results["versions"].items():
        seeds = ", ".join(f"{x[0]:+.1f}" for x in r["per_seed"].values())
        delays = ", ".join(f"d{d} {x[0]:+.1f}" for d, x in r["per_delay"].items())
        lines.append(
            f"| {v} | {r['split']} | {len(r['training_seeds'])} | {r['pairs']} | {100 * r['seeing']:.1f}% "
            f"| {100 * r['blind']:.1f}% | {interval(r['paired'])} "
            f"| {seeds} | {delays} |"
        )
    for v, r in results["versions"].items():
        lines += [
            "",
            f"## {v} by task",
            "",
            "| task | with velocities | blind | paired |",
            "|---|---|---|---|",
        ]
        for t, x in r["per_task"].items():
            lines.append(
                f"| {t} | {100 * x['seeing']:.1f}% | {100 * x['blind']:.1f}% | {interval(x['paired'])} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("work", type=Path)
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results/motion_certificate"))
    args = parser.parse_args()
    versions = sorted(p.name for p in args.work.iterdir() if p.is_dir() and any(p.glob("eval_seeing_s*")))
    results = {"dsdyn": dsdyn.__version__, "versions": {v: version_summary(args.work / v) for v in versions}}
    args.results.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.results / "results.json", results)
    (args.results / "report.md").write_text(report(results))
    print(report(results))


if __name__ == "__main__":
    main()
