"""Pair benchmarks/execution_horizon.sh's runs: the state planner with chunks of H = 16 executed K = 10
steps against H = 8, K = 5, per training seed and pooled, overall, per delay and per task.

    python benchmarks/execution_horizon.py WORK/v1 [--results benchmarks/results/execution_horizon]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from motion_certificate import interval, points, tagged

import dsdyn
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.reports import paired_difference, rate, run_episodes


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("work", type=Path)
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results/execution_horizon"))
    args = parser.parse_args()
    seeds = sorted(
        p.name.removeprefix("eval_h16_k10_")
        for p in args.work.glob("eval_h16_k10_s*")
        if (p / "results.json").exists()
        and (args.work / f"eval_seeing_{p.name[13:]}" / "results.json").exists()
    )
    if not seeds:
        raise SystemExit(f"{args.work} holds no finished pair of runs")
    k10 = {s: run_episodes(args.work / f"eval_h16_k10_{s}") for s in seeds}
    k5 = {s: run_episodes(args.work / f"eval_seeing_{s}") for s in seeds}
    a = [r for s in seeds for r in tagged(k10[s], s)]
    b = [r for s in seeds for r in tagged(k5[s], s)]
    delays = sorted({r["delay"] for r in a})
    tasks = list(dict.fromkeys(r["task"].split("@")[0] for r in a))
    first = json.loads((args.work / f"eval_seeing_{seeds[0]}" / "results.json").read_text())
    results = {
        "dsdyn": dsdyn.__version__,
        "dynbench": first.get("dynbench"),
        "split": first.get("split"),
        "training_seeds": seeds,
        "pairs": len(a),
        "h16_k10": {str(d): rate(a, delay=d)["success"] for d in delays},
        "h8_k5": {str(d): rate(b, delay=d)["success"] for d in delays},
        "paired": points(paired_difference(a, b)),
        "per_seed": {s: points(paired_difference(k10[s], k5[s])) for s in seeds},
        "per_delay": {str(d): points(paired_difference(a, b, delay=d)) for d in delays},
        "per_task": {
            t: points(
                paired_difference(
                    [r for r in a if r["task"].startswith(t + "@")],
                    [r for r in b if r["task"].startswith(t + "@")],
                )
            )
            for t in tasks
        },
    }
    lines = [
        "# The paper's slow stream on state: H = 16, K = 10 against H = 8, K = 5",
        "",
        f"`benchmarks/execution_horizon.sh`, DynBench {'/'.join(results['dynbench'] or [])}, "
        f"{results['split']} split, {len(seeds)} training seeds, {len(a)} paired episodes; "
        "the planner alone.",
        "",
        "| delay | H 16, K 10 | H 8, K 5 | paired, points |",
        "|---|---|---|---|",
    ]
    for d in delays:
        p = results["per_delay"][str(d)]
        lines.append(
            f"| {d} | {100 * results['h16_k10'][str(d)]:.1f}% | {100 * results['h8_k5'][str(d)]:.1f}% "
            f"| {interval(p)} |"
        )
    p = results["paired"]
    lines += [
        "",
        f"Over every delay: {interval(p)}; per training seed: "
        + ", ".join(f"{x[0]:+.1f}" for x in results["per_seed"].values()),
        "",
    ]
    args.results.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.results / "results.json", results)
    (args.results / "report.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
