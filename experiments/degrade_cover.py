"""The summary of experiments/degrade_cover.sh and experiments/perception_variant.sh: success of each
planner under each condition, paired against its own clean run (the robustness bar: every condition at
most 10 points under clean, 70% occlusion at most 15) and against the default planner of the same
training seed (planner_base-sS); each variant against the default pooled over the training seeds (each
seed's episodes paired with its own default); and every two variants of one training seed against
each other (what one option adds on top of another).

    python experiments/degrade_cover.py EVAL_DIR RESULTS_STEM COMMAND [TITLE]

EVAL_DIR holds one folder per planner (planner_NAME-sS, planner_base-sS), each a folder per
condition with eval's results.json. Writes RESULTS_STEM.json and RESULTS_STEM.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dsdyn.io.reports import paired_difference, run_episodes

TITLE = "Occluders over the objects in perception training"

BAR = {"occlusion=0.7": 15.0, "target-occlusion=0.7": 15.0}
"""Points a condition may lose against clean (10 unless named here)."""


def _runs(folder: Path) -> dict[str, list[dict]]:
    """Each condition's episodes under one planner's folder."""
    return {p.name: run_episodes(p) for p in sorted(folder.iterdir()) if (p / "results.json").is_file()}


def _rate(episodes: list[dict]) -> float:
    return 100.0 * sum(e["success"] for e in episodes) / len(episodes)


def summarise(eval_dir: Path) -> dict:
    planners = {p.name: _runs(p) for p in sorted(eval_dir.iterdir()) if p.is_dir()}
    out = {"planners": {}}
    for name, runs in planners.items():
        clean = runs.get("clean")
        row = {
            "success": {c: _rate(eps) for c, eps in runs.items()},
            "first_stage": {
                c: 100.0 * sum(e["milestone"] for e in eps) / len(eps) for c, eps in runs.items()
            },
        }
        if clean:
            row["minus_clean"] = {
                c: paired_difference(eps, clean) for c, eps in runs.items() if c not in ("clean", "clean_d0")
            }
            row["bar"] = {
                c: row["success"][c] >= row["success"]["clean"] - BAR.get(c, 10.0)
                for c in row["minus_clean"]
                if c != "blink_hold"
            }
        variant, seed = _seeded(name)
        base = planners.get(f"planner_base-s{seed}")
        if variant != "base" and base:
            row["minus_base"] = {c: paired_difference(eps, base[c]) for c, eps in runs.items() if c in base}
        out["planners"][name] = row
    out["pooled"] = _pooled(planners)
    out["between"] = _between(planners)
    return out


def _seeded(name: str) -> tuple[str, str]:
    """planner_NAME-sS -> (NAME, S)."""
    stem, _, seed = name.removeprefix("planner_").rpartition("-s")
    return stem, seed


def _pooled(planners: dict[str, dict[str, list[dict]]]) -> dict:
    """Each variant against the default over all the training seeds both have, condition by condition:
    the episodes of every seed paired with the default of that seed (so the interval is the episodes'
    noise over 90 pairs a seed, not the spread between training seeds, which `seeds` shows)."""
    out: dict[str, dict] = {}
    for name, runs in planners.items():
        variant, seed = _seeded(name)
        base = planners.get(f"planner_base-s{seed}")
        if variant == "base" or base is None:
            continue
        row = out.setdefault(variant, {})
        for c, eps in runs.items():
            if c in base:
                cell = row.setdefault(c, {"a": [], "b": [], "seeds": {}})
                cell["a"] += [{**e, "task": f"{e['task']}@s{seed}"} for e in eps]
                cell["b"] += [{**e, "task": f"{e['task']}@s{seed}"} for e in base[c]]
                cell["seeds"][seed] = paired_difference(eps, base[c])["mean"]
    return {
        v: {c: {**paired_difference(d["a"], d["b"]), "seeds": d["seeds"]} for c, d in row.items()}
        for v, row in out.items()
    }


def _between(planners: dict[str, dict[str, list[dict]]]) -> dict:
    """Every two variants of one training seed (other than the default), the later name in sorted order
    minus the earlier, condition by condition: what one option adds on top of another."""
    out = {}
    names = [n for n in planners if _seeded(n)[0] != "base"]
    for i, a in enumerate(names):
        for b in names[:i]:
            if _seeded(a)[1] == _seeded(b)[1]:
                runs, other = planners[a], planners[b]
                out[f"{a} - {b}"] = {
                    c: paired_difference(eps, other[c]) for c, eps in runs.items() if c in other
                }
    return out


def _cell(diff: dict) -> str:
    low, high = diff["ci95"]
    return f"{100 * diff['mean']:+.1f} [{100 * low:+.1f}, {100 * high:+.1f}]"


def markdown(result: dict) -> str:
    rows = result["planners"]
    conditions = sorted({c for r in rows.values() for c in r["success"]}, key=_order)
    lines = [
        f"# {result.get('title', TITLE)}",
        "",
        f"Written by experiments/degrade_cover.py: `{result['command']}` ({result['machine']}).",
        "The planner alone (dsdyn-no-refiner) at delay 2, K = 5, 10 seeds a task (90 episodes a cell),",
        "clean_d0 at delay 0 (50 a task); blink_hold is blink with eval --hold-dark-frames.",
        "",
        "| planner | " + " | ".join(conditions) + " |",
        "|---|" + "---|" * len(conditions),
    ]
    for name, r in rows.items():
        cells = []
        for c in conditions:
            s = f"{r['success'][c]:.1f}" if c in r["success"] else "-"
            if c in r.get("bar", {}) and not r["bar"][c]:
                s += " (x)"
            cells.append(s)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "(x): below the bar (clean - 10 points; - 15 at 70% occlusion).", ""]
    tables = {
        "against its own clean run": {n: r["minus_clean"] for n, r in rows.items() if "minus_clean" in r},
        "against the default of the same training seed (planner_base)": {
            n: r["minus_base"] for n, r in rows.items() if "minus_base" in r
        },
        "against the default over the training seeds, each seed's episodes paired with its own default": {
            f"{v}, training seeds {', '.join(next(iter(d.values()))['seeds'])}": d
            for v, d in result.get("pooled", {}).items()
        },
        "one variant against another of the same training seed": result.get("between", {}),
    }
    for title, have in tables.items():
        if not have:
            continue
        cols = sorted({c for d in have.values() for c in d}, key=_order)
        lines += [f"Paired, points [95% interval], {title}:", ""]
        lines += ["| planner | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for n, d in have.items():
            lines.append(f"| {n} | " + " | ".join(_cell(d[c]) if c in d else "-" for c in cols) + " |")
        lines.append("")
    return "\n".join(lines)


def _order(condition: str) -> tuple[int, str]:
    first = ["clean", "clean_d0"]
    return (first.index(condition), "") if condition in first else (2, condition)


def main() -> None:
    eval_dir, stem, command = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
    title = sys.argv[4] if len(sys.argv) > 4 else TITLE
    result = {"title": title, "command": command, "machine": "2 CPU cores, no GPU", **summarise(eval_dir)}
    stem.parent.mkdir(parents=True, exist_ok=True)
    # a stem may hold dots (cover0.5): the suffixes are appended, not substituted
    stem.with_name(stem.name + ".json").write_text(json.dumps(result, indent=1) + "\n")
    stem.with_name(stem.name + ".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
