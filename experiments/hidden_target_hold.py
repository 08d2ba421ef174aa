"""The summary of experiments/hidden_target_hold.sh: per condition, the planner alone with and without
--hold-hidden-target on the same episodes (paired), and how many of its readings the hold carried.

    python experiments/hidden_target_hold.py BASELINES HELD RESULTS CONDITION...

BASELINES/CONDITION and HELD/CONDITION are eval runs (their delay-2 episodes are paired).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dsdyn.io.artifacts import write_json_atomic
from dsdyn.io.reports import paired_difference, rate


def episodes(folder: Path) -> list[dict]:
    return [e for e in json.loads((folder / "results.json").read_text())["episodes"] if e["delay"] == 2]


def main() -> None:
    base, held_runs, res = (Path(a) for a in sys.argv[1:4])
    conditions = sys.argv[4:]
    res.mkdir(parents=True, exist_ok=True)
    rows = {}
    for c in conditions:
        without, held = episodes(base / c), episodes(held_runs / c)
        readings = sum(e["readings"] for e in held)
        rows[c] = {
            "without": rate(without),
            "held": rate(held),
            "paired": paired_difference(held, without),
            "readings_carried": sum(e["readings_held"] for e in held) / max(1, readings),
        }
    made_by = json.loads((held_runs / conditions[0] / "manifest.json").read_text())
    summary = {
        "planner": made_by["inputs"].get("planner"),
        "git_revision": made_by.get("git_revision"),
        "rows": rows,
    }
    write_json_atomic(res / "summary.json", summary)
    lines = [
        "# The hidden target carried (eval --hold-hidden-target), the planner alone at delay 2",
        "",
        "Written by experiments/hidden_target_hold.py; success %, paired over the same episodes.",
        "",
        "| condition | without | held | paired, points | readings carried |",
        "|---|---|---|---|---|",
    ]
    for c, r in rows.items():
        p = r["paired"]
        lines.append(
            f"| {c} | {100 * r['without']['success']:.1f} | {100 * r['held']['success']:.1f} "
            f"| {100 * p['mean']:+.1f} [{100 * p['ci95'][0]:+.1f}, {100 * p['ci95'][1]:+.1f}] "
            f"(n={p['pairs']}) "
            f"| {100 * r['readings_carried']:.0f}% |"
        )
    (res / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
