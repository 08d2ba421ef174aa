"""Two evaluations of the same seeds, side by side: success and first stage per task, and their paired
difference (overall, per task and per delay) with a 95% interval.

    python benchmarks/compare_evals.py NEW OLD [--out JSON] [--md MARKDOWN]

NEW and OLD are `dsdyn eval` output folders (or their results.json). Prints a Markdown table; with
--out, writes the numbers as JSON (for benchmarks/results/), with --md the table (each file written
whole or not at all).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dsdyn.io.artifacts import atomic_path, write_json_atomic
from dsdyn.io.reports import paired_difference, rate


def episodes(path: Path) -> list[dict]:
    """The episode rows of an eval folder or of its results.json."""
    path = path / "results.json" if path.is_dir() else path
    return json.loads(path.read_text())["episodes"]


def compare(new: list[dict], old: list[dict]) -> dict:
    tasks = list(dict.fromkeys(r["task"] for r in new))
    per_task = {}
    for task in tasks:
        a, b = [r for r in new if r["task"] == task], [r for r in old if r["task"] == task]
        per_task[task] = {"new": rate(a), "old": rate(b), "paired": paired_difference(a, b)}
    delays = sorted({r["delay"] for r in new})
    return {
        "new": rate(new),
        "old": rate(old),
        "paired": paired_difference(new, old),
        "per_task": per_task,
        "per_delay": {str(d): paired_difference(new, old, delay=d) for d in delays},
    }


def pct(x: float) -> str:
    return f"{100 * x:.0f}"


def table(result: dict, names: tuple[str, str]) -> str:
    lines = [
        f"| task | {names[0]} success (first stage) | {names[1]} success (first stage) | paired, points |",
        "|---|---|---|---|",
    ]
    rows = list(result["per_task"].items()) + [("all", result)]
    for task, r in rows:
        d = r["paired"]
        lines.append(
            f"| {task} | {pct(r['new']['success'])} ({pct(r['new']['first_stage'])}) "
            f"| {pct(r['old']['success'])} ({pct(r['old']['first_stage'])}) "
            f"| {100 * d['mean']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] |"
        )
    per_delay = ", ".join(
        f"d={d} {100 * p['mean']:+.1f} [{100 * p['ci95'][0]:+.1f}, {100 * p['ci95'][1]:+.1f}]"
        for d, p in result["per_delay"].items()
    )
    return "\n".join(lines) + f"\n\npaired by delay: {per_delay}"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("new", type=Path)
    parser.add_argument("old", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--md", type=Path, default=None)
    args = parser.parse_args()
    for path in (args.new, args.old):
        if not (path / "results.json" if path.is_dir() else path).is_file():
            parser.error(f"{path} holds no results.json: pass a `dsdyn eval` output folder")
    result = compare(episodes(args.new), episodes(args.old))
    result["inputs"] = {"new": str(args.new), "old": str(args.old)}
    text = table(result, (args.new.name, args.old.name))
    print(text)
    if args.out:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    if args.md:
        with atomic_path(args.md) as tmp:
            tmp.write_text(text + "\n")
        print(f"wrote {args.md}")


if __name__ == "__main__":
    main()
