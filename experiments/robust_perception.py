"""The summary of experiments/robust_perception.sh: success under each image condition at delay 2 for
the clean-trained full planner, the degraded-trained full planner and the degraded-trained no-flow planner,
with the paired differences that answer the questions (what degraded training adds, what the motion
stream adds under degradation, what holding the last good frame adds), the bar (every condition at
least clean - 10 points, 70% occlusion clean - 15) and the clean cost at delay 0.

    python experiments/robust_perception.py OUT RESULTS   (OUT: the script's work folder)

Where the script did not evaluate the clean-trained planner (no planner_full in its folder), the committed
evaluations of the same recipe on the same seeds stand in: the DynBench table's planner alone (clean at
delay 2, paired per episode; each condition's success from the table's summary, unpaired) and the
recipe's evaluation at delay 0.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dsdyn.io.reports import paired_difference

PLANNERS = {
    "full": "full, clean images",
    "full_degrade": "full, --degrade",
    "no-flow_degrade": "no-flow, --degrade",
}
"""The planners' folders and labels; the degraded full planner's other training seeds (full_degrade-sS,
the script's TRAIN_SEEDS) are found in the work folder."""


def label(planner: str) -> str:
    """A planner folder's label in the tables."""
    if planner.startswith("full_degrade-s"):
        return f"full, --degrade, training seed {planner.removeprefix('full_degrade-s')}"
    return PLANNERS[planner]


TABLE = Path("benchmarks/results/eval_table_default")
RECIPE_D0 = Path("benchmarks/results/planner_recipe/defaults_full/results.json")
CONDITIONS = ["clean", "blink", "blink_hold", "high-light", "low-light", "noise",
              "occlusion=0.2", "occlusion=0.5", "occlusion=0.7"]  # fmt: skip


def main(out: Path, res: Path) -> None:
    seeds = sorted(d.name for d in out.glob("full_degrade-s*") if d.is_dir())
    planners = ["full", "full_degrade", *seeds, "no-flow_degrade"]
    degraded_full = ["full_degrade", *seeds]
    runs = {
        f"{p}/{c}": json.loads((out / p / c / "results.json").read_text())["episodes"]
        for p in planners
        for c in [*CONDITIONS, "clean_d0"]
        if (out / p / c / "results.json").exists()
    }
    committed = "full/clean" not in runs
    if committed:
        runs["full/clean"] = [
            r for r in episodes(TABLE / "methods" / "dsdyn-no-refiner.json") if r["delay"] == 2
        ]
        runs["full/clean_d0"] = episodes(RECIPE_D0)

    def success(name: str) -> float:
        return round(100 * sum(r["success"] for r in runs[name]) / len(runs[name]), 1)

    def paired(a: str, b: str) -> list[float] | None:
        if a not in runs or b not in runs:
            return None
        d = paired_difference(runs[a], runs[b])
        return [round(100 * d["mean"], 1), *(round(100 * x, 1) for x in d["ci95"])]

    table = {p: {c: success(f"{p}/{c}") for c in CONDITIONS if f"{p}/{c}" in runs} for p in planners}
    if committed:  # the table's conditions: success only, no episodes committed
        robust = json.loads((TABLE / "summary.json").read_text())["robustness"]["dsdyn-no-refiner"]
        table["full"].update({c: round(100 * v["success"], 1) for c, v in robust.items() if c != "clean"})
    summary = {
        "delay": 2,
        "clean_trained": f"committed: {TABLE} and {RECIPE_D0}" if committed else "evaluated here",
        "episodes": {name: len(rows) for name, rows in runs.items()},
        "success": table,
        "degraded_minus_clean": {
            p: {c: paired(f"{p}/{c}", f"full/{c}") for c in CONDITIONS} for p in degraded_full
        },
        "flow_minus_no_flow_degraded": {
            p: {c: paired(f"{p}/{c}", f"no-flow_degrade/{c}") for c in CONDITIONS} for p in degraded_full
        },
        "condition_minus_clean": {
            p: {c: paired(f"{p}/{c}", f"{p}/clean") for c in CONDITIONS[1:]} for p in planners
        },
        "bar_met": {p: bar(row, "blink") for p, row in table.items() if "clean" in row},
        "bar_met_with_hold": {p: bar(row, "blink_hold") for p, row in table.items() if "blink_hold" in row},
        "clean_d0": {
            p: {
                "success": success(f"{p}/clean_d0"),
                "minus_clean": None if p == "full" else paired(f"{p}/clean_d0", "full/clean_d0"),
            }
            for p in ["full", *degraded_full]
            if f"{p}/clean_d0" in runs
        },
    }
    res.mkdir(parents=True, exist_ok=True)
    (res / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (res / "summary.md").write_text(markdown(summary))
    print(markdown(summary))


def episodes(path: Path) -> list[dict]:
    """The episodes of an eval results.json, or of a committed one with its outcomes as columns and rows."""
    result = json.loads(path.read_text())
    if "episodes" in result:
        return result["episodes"]
    return [dict(zip(result["outcomes"]["columns"], row)) for row in result["outcomes"]["rows"]]


def bar(row: dict[str, float], blink: str) -> bool:
    """Every condition at least clean - 10 points, 70% occlusion clean - 15 (blink measured as `blink`:
    blink, or blink_hold with the last good frame held)."""
    conditions = [c for c in CONDITIONS[1:] if c not in ("blink", "blink_hold")] + [blink]
    return all(row[c] >= row["clean"] - (15 if c == "occlusion=0.7" else 10) for c in conditions if c in row)


def markdown(s: dict) -> str:
    def cell(v) -> str:
        return "-" if v is None else f"{v[0]:+.1f} [{v[1]:+.1f}, {v[2]:+.1f}]"

    lines = [
        "# Perception trained on degraded images: the planner alone at delay 2",
        "",
        "Written by experiments/robust_perception.py from experiments/robust_perception.sh's eval runs.",
        "Success (%) on the same seeds in every cell (10 a task, 90 a cell); blink_hold is blink with",
        "eval --hold-dark-frames. The clean-trained planner: "
        + s["clean_trained"]
        + " (its conditions unpaired where committed).",
        "",
        "| planner | " + " | ".join(CONDITIONS) + " | bar met | with the hold |",
        "|---|" + "---|" * (len(CONDITIONS) + 2),
    ]
    for p, row in s["success"].items():
        values = " | ".join(f"{row[c]:.1f}" if c in row else "-" for c in CONDITIONS)
        bars = f"{s['bar_met'].get(p, '-')} | {s['bar_met_with_hold'].get(p, '-')}"
        lines.append(f"| {label(p)} | {values} | {bars} |")
    degraded_full = list(s["degraded_minus_clean"])
    header = [f"{label(p)} - clean images" for p in degraded_full]
    header += [f"{label(p)} - no-flow, --degrade" for p in degraded_full]
    lines += [
        "",
        "Paired differences, points [95% interval] (against clean images: clean only where committed):",
        "",
        "| condition | " + " | ".join(header) + " |",
        "|---|" + "---|" * len(header),
    ]
    for c in CONDITIONS:
        cells = [
            cell(s[k][p][c])
            for k in ("degraded_minus_clean", "flow_minus_no_flow_degraded")
            for p in degraded_full
        ]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines += ["", "Clean at delay 0 (50 a task, 450 paired episodes):", ""]
    for p, d in s["clean_d0"].items():
        versus = "" if d["minus_clean"] is None else f", {cell(d['minus_clean'])} against clean images"
        lines.append(f"- {label(p)}: {d['success']}%{versus}")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
