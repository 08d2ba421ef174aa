"""Pair two families of eval runs in one folder, trained on several seeds: FOLDER/eval_<new>_s<k> against
FOLDER/eval_<old>_s<k>, each seed's pairs kept apart, pooled overall, per delay and per task (the
benchmark scripts that rank one change on three training seeds: motion_certificate, execution_horizon,
motion_images).

    python benchmarks/paired_runs.py FOLDER NEW OLD [--results DIR --title TEXT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import dsdyn
from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.reports import paired_difference, rate, run_episodes


def points(d: dict) -> list[float]:
    """A paired difference as [mean, low, high] in points."""
    return [round(100 * x, 1) for x in (d["mean"], *d["ci95"])]


def interval(p: list[float]) -> str:
    """[mean, low, high] as +m.m [+l.l, +h.h]."""
    return f"{p[0]:+.1f} [{p[1]:+.1f}, {p[2]:+.1f}]"


def pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def tagged(rows: list[dict], seed: str) -> list[dict]:
    """Rows of one training seed, their task tagged with it, so pooling keeps the seeds' pairs apart."""
    return [r | {"task": f"{r['task']}@{seed}"} for r in rows]


def pair(folder: Path, new: str, old: str) -> dict:
    """Every training seed with both runs finished: success of each, paired new - old per seed, pooled,
    per delay and per task (points, 95% intervals)."""
    seeds = sorted(
        p.name.removeprefix(f"eval_{new}_")
        for p in folder.glob(f"eval_{new}_s*")
        if (p / "results.json").exists()
        and (folder / f"eval_{old}_{p.name.removeprefix(f'eval_{new}_')}" / "results.json").exists()
    )
    if not seeds:
        raise SystemExit(f"{folder} holds no finished pair of eval_{new}_s* and eval_{old}_s* runs")
    runs = {s: {k: run_episodes(folder / f"eval_{k}_{s}") for k in (new, old)} for s in seeds}
    a = [r for s in seeds for r in tagged(runs[s][new], s)]
    b = [r for s in seeds for r in tagged(runs[s][old], s)]
    first = json.loads((folder / f"eval_{new}_{seeds[0]}" / "results.json").read_text())

    def of(rows: list[dict], task: str) -> list[dict]:
        return [r for r in rows if r["task"].startswith(task + "@")]

    delays = sorted({r["delay"] for r in a})
    tasks = list(dict.fromkeys(r["task"].split("@")[0] for r in a))
    return {
        "new": new,
        "old": old,
        "dynbench": first.get("dynbench", ["v0"]),
        "split": first.get("split", "dev"),
        "execute": first.get("execute"),
        "training_seeds": seeds,
        "pairs": len(a),
        new: rate(a)["success"],
        old: rate(b)["success"],
        "paired": points(paired_difference(a, b)),
        "per_seed": {s: points(paired_difference(runs[s][new], runs[s][old])) for s in seeds},
        "per_delay": {
            str(d): {
                new: rate(a, delay=d)["success"],
                old: rate(b, delay=d)["success"],
                "paired": points(paired_difference(a, b, delay=d)),
            }
            for d in delays
        },
        "per_task": {
            t: {
                new: rate(of(a, t))["success"],
                old: rate(of(b, t))["success"],
                "paired": points(paired_difference(of(a, t), of(b, t))),
            }
            for t in tasks
        },
    }


def report(title: str, results: dict[str, dict]) -> str:
    """Markdown: one row per pairing (overall, per seed, per delay), then each pairing by task."""
    lines = [f"# {title}", "", "Points: the first minus the second, paired by episode, 95% intervals.", ""]
    lines += ["| runs | DynBench, split | seeds | pairs | first | second | paired | per seed | per delay |"]
    lines += ["|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        seeds = ", ".join(f"{x[0]:+.1f}" for x in r["per_seed"].values())
        delays = ", ".join(f"d{d} {x['paired'][0]:+.1f}" for d, x in r["per_delay"].items())
        lines.append(
            f"| {name}: {r['new']} vs {r['old']} | {'/'.join(r['dynbench'])} {r['split']} "
            f"| {len(r['training_seeds'])} | {r['pairs']} | {pct(r[r['new']])} | {pct(r[r['old']])} "
            f"| {interval(r['paired'])} | {seeds} | {delays} |"
        )
    for name, r in results.items():
        lines += ["", f"**{name} by task**", "", f"| task | {r['new']} | {r['old']} | paired |"]
        lines += ["|---|---|---|---|"]
        for t, x in r["per_task"].items():
            lines.append(f"| {t} | {pct(x[r['new']])} | {pct(x[r['old']])} | {interval(x['paired'])} |")
    return "\n".join(lines) + "\n"


def save(out: Path, title: str, results: dict[str, dict]) -> None:
    """results.json and report.md under `out`, and the report printed."""
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", {"dsdyn": dsdyn.__version__, "title": title, "runs": results})
    (out / "report.md").write_text(report(title, results))
    print(report(title, results))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folder", type=Path)
    parser.add_argument("new")
    parser.add_argument("old")
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--title", default="Paired runs")
    args = parser.parse_args()
    save(args.results, args.title, {args.folder.name: pair(args.folder, args.new, args.old)})


if __name__ == "__main__":
    main()
